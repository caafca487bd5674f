//! The control server (`relume::control`): its HTTP and WebSocket API, its cost under load, the
//! EM it shows, and the control page in a real browser.

/// The control page in headless Chromium: a slider changes the frames that follow.
mod browser_page;
/// Shared helpers: a tiny recorded capture and run file, real and fake pipelines, HTTP.
mod control_util;
/// The HTTP API over loopback: status, token, validation, edit file, pause, WebSocket, real runs.
mod http_api;
/// The server shows the run's own EM, or refuses to start naming the file that failed.
mod runs_own_em;
/// A flooding client neither stalls nor drops frames nor grows memory.
mod under_load;
