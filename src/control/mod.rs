//! The live control server: JSON over HTTP plus a WebSocket, and a single-file web page,
//! served from a tokio runtime on its own thread beside the pipeline's threads.
//!
//! | method | path | token | what |
//! | --- | --- | --- | --- |
//! | GET | `/` | no | the control page (`page.html`, self-contained) |
//! | GET | `/api/status` | no | [`state::Status`]: fps, metrics, weights, energies, edits, paused |
//! | POST | `/api/edits` | yes | `{"edits": [SPEC or TABLE, ...]}`; a bad entry → 400 naming `edits[i]` |
//! | POST | `/api/rotation` | yes | `{"yaw_deg": N}` (or `null` to clear): EM yaw override |
//! | POST | `/api/pause`, `/api/resume` | yes | hold / release the relight workers |
//! | GET | `/api/edits/file` | no | the live edits as an edit file (TOML, `[[edits]]`) |
//! | GET | `/api/frame.png` | no | the latest reduced-size relit frame (`x-relume-step` header) |
//! | GET | `/api/em.png` | no | the run's EM, tone-mapped, unrotated |
//! | GET | `/ws` | for edits | pushes status (text) and frames (binary PNG); accepts the POST bodies as `{"type": "edits"|"rotation"|"pause"|"resume", ...}` |
//!
//! The token goes in `Authorization: Bearer TOKEN` or `?token=TOKEN`. The pipeline only ever
//! touches latest-value state here (see [`state`]), so clients cannot slow or stall it.
//!
//! ## How the run is wired to the server ([`crate::process::LiveControls`])
//!
//! * **Edits and pause**: the server writes `LiveControls::edits` and `LiveControls::paused`;
//!   `RelumeProcessor::process` reads them once per step.
//! * **Preview**: [`run_with_control`] installs a `LiveControls::on_frame` hook that offers every
//!   relit frame to [`state::ControlState::offer_frame`] (rate-limited and `try_lock`ed inside;
//!   ~0.1 µs when skipped); `RelumeProcessor::process` calls it after `relight_planar_f16`.
//! * **EM yaw**: `/api/rotation` writes `LiveControls::yaw_override` (degrees about +Y), which the
//!   weight track reads when it factorises a new grid point (composed after the track's rotation;
//!   the offline smoother's precomputed grid ignores it), and keeps a copy in
//!   `ControlState::yaw_override` for the status.
//! * **Pause vs stop**: `RelumeProcessor::process` sleeps while paused without looking at the stop
//!   flag, so [`run_with_control`] runs a watcher thread that releases the pause on a stop.
//!
//! * **Metrics**: the run publishes its metrics through `LiveControls::metrics` (a
//!   `relume_pipeline::metrics::MetricsHandle`): the status's `metrics` is the run so far and
//!   `live` the last second (per-stage ms, queue depths, fps, latency p99), refreshed once a
//!   second; `fps` is still estimated from the step counter.

pub mod state;

use crate::process::{build_and_run, LiveControls, Overrides, RunFile};
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{DefaultBodyLimit, RawQuery, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use serde::Deserialize;
use serde_json::json;
use state::{ControlState, EditInput};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// The page served at `/`.
pub const PAGE: &str = include_str!("page.html");
/// Largest request body or WebSocket message, bytes.
pub const MAX_BODY: usize = 64 * 1024;

/// Errors of the control server.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ControlError {
    #[error("control server: `{addr}` is not an address (IP:PORT, e.g. 127.0.0.1:8080)")]
    BadAddr { addr: String },
    #[error("control server: cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("control server: cannot start its runtime thread: {0}")]
    Runtime(std::io::Error),
}

/// A running control server; dropping it (or [`ControlServer::shutdown`]) stops it.
pub struct ControlServer {
    addr: SocketAddr,
    token: String,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ControlServer {
    /// The address it listens on (the real port when started on port 0).
    #[must_use]
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
    /// The token state-changing requests need.
    #[must_use]
    pub fn token(&self) -> &str {
        &self.token
    }
    /// The page's URL with the token.
    #[must_use]
    pub fn url(&self) -> String {
        format!("http://{}/?token={}", self.addr, self.token)
    }
    /// Stops the server and waits for its thread.
    pub fn shutdown(mut self) {
        self.stop_now();
    }
    fn stop_now(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        self.stop_now();
    }
}

/// A random 128-bit token, hex (from `/dev/urandom`; falls back to the std hasher's random keys).
#[must_use]
pub fn new_token() -> String {
    use std::io::Read;
    let mut b = [0u8; 16];
    let ok = std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .is_ok();
    if !ok {
        use std::hash::{BuildHasher, Hasher};
        for (i, chunk) in b.chunks_mut(8).enumerate() {
            let mut h = std::collections::hash_map::RandomState::new().build_hasher();
            h.write_usize(i);
            h.write_u128(
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos()),
            );
            chunk.copy_from_slice(&h.finish().to_le_bytes());
        }
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Starts the control server on `addr` (use a loopback address unless the page must be reachable
/// from elsewhere) with `token` (`None`: a random one). Returns once the socket is bound.
///
/// # Errors
/// The address cannot be bound, or the runtime thread cannot start.
pub fn serve(
    addr: SocketAddr,
    state: Arc<ControlState>,
    token: Option<String>,
) -> Result<ControlServer, ControlError> {
    if !addr.ip().is_loopback() {
        tracing::warn!(%addr, "control server listening beyond loopback");
    }
    let listener =
        std::net::TcpListener::bind(addr).map_err(|source| ControlError::Bind { addr, source })?;
    let bound = listener
        .local_addr()
        .map_err(|source| ControlError::Bind { addr, source })?;
    listener
        .set_nonblocking(true)
        .map_err(|source| ControlError::Bind { addr, source })?;
    let token = token.unwrap_or_else(new_token);
    let app = App {
        state,
        token: Arc::from(token.as_str()),
    };
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(ControlError::Runtime)?;
    let thread = std::thread::Builder::new()
        .name("relume-control".into())
        .spawn(move || {
            rt.block_on(async move {
                let listener = match tokio::net::TcpListener::from_std(listener) {
                    Ok(l) => l,
                    Err(e) => {
                        tracing::error!("control server: {e}");
                        return;
                    }
                };
                let sampler = {
                    let st = app.state.clone();
                    tokio::spawn(async move {
                        let mut iv = tokio::time::interval(Duration::from_millis(200));
                        loop {
                            iv.tick().await;
                            st.sample_rate();
                        }
                    })
                };
                let r = axum::serve(listener, router(app))
                    .with_graceful_shutdown(async {
                        let _ = rx.await;
                    })
                    .await;
                sampler.abort();
                if let Err(e) = r {
                    tracing::error!("control server: {e}");
                }
            });
        })
        .map_err(ControlError::Runtime)?;
    Ok(ControlServer {
        addr: bound,
        token,
        stop: Some(tx),
        thread: Some(thread),
    })
}

#[derive(Clone)]
struct App {
    state: Arc<ControlState>,
    token: Arc<str>,
}

impl App {
    fn authorized(&self, headers: &HeaderMap, query: Option<&str>) -> bool {
        let from_header = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::trim);
        let from_query = query.and_then(|q| {
            q.split('&')
                .find_map(|kv| kv.strip_prefix("token="))
                .map(|v| v.to_owned())
        });
        let given = from_header.map(str::to_owned).or(from_query);
        given.is_some_and(|g| constant_time_eq(g.as_bytes(), self.token.as_bytes()))
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn router(app: App) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/status", get(status))
        .route("/api/edits", post(post_edits))
        .route("/api/edits/file", get(edit_file))
        .route("/api/rotation", post(post_rotation))
        .route("/api/pause", post(pause))
        .route("/api/resume", post(resume))
        .route("/api/frame.png", get(frame_png))
        .route("/api/em.png", get(em_png))
        .route("/ws", get(ws))
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .with_state(app)
}

fn error(code: StatusCode, body: serde_json::Value) -> Response {
    (code, axum::Json(body)).into_response()
}

fn unauthorized() -> Response {
    error(
        StatusCode::UNAUTHORIZED,
        json!({"error": "missing or wrong token: send `Authorization: Bearer TOKEN` or `?token=TOKEN`", "field": "token"}),
    )
}

async fn page() -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        PAGE,
    )
}

async fn status(State(app): State<App>) -> Response {
    axum::Json(app.state.status()).into_response()
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EditsBody {
    edits: Vec<serde_json::Value>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RotationBody {
    yaw_deg: Option<f64>,
}

/// What a client asks for, over HTTP (the body) or the WebSocket (tagged with `type`).
enum Command {
    Edits(Vec<serde_json::Value>),
    Rotation(Option<f64>),
    Pause(bool),
}

/// Applies a command; the error is an HTTP status and a JSON body naming the field.
fn apply(
    state: &ControlState,
    cmd: Command,
) -> Result<serde_json::Value, (StatusCode, serde_json::Value)> {
    match cmd {
        Command::Edits(raw) => {
            let reject = |r: state::EditRejection| {
                (
                    StatusCode::BAD_REQUEST,
                    json!({"error": r.to_string(), "field": r.field, "token": r.token, "message": r.message}),
                )
            };
            if raw.len() > state::MAX_EDITS {
                return Err(reject(state::EditRejection {
                    field: "edits".into(),
                    token: None,
                    message: format!("{} edits; at most {}", raw.len(), state::MAX_EDITS),
                }));
            }
            let input = EditInput::list_from_json(raw).map_err(reject)?;
            let edits = state.validate_edits(&input).map_err(reject)?;
            let specs: Vec<String> = edits.iter().map(|k| k.edit.to_string()).collect();
            state.set_edits(edits);
            Ok(json!({"ok": true, "edits": specs, "edits_version": state.edits_version()}))
        }
        Command::Rotation(yaw) => {
            if let Some(y) = yaw {
                if !y.is_finite() {
                    return Err((
                        StatusCode::BAD_REQUEST,
                        json!({"error": format!("yaw_deg = {y}: must be a finite number of degrees"), "field": "yaw_deg"}),
                    ));
                }
            }
            let y = yaw.map(|y| (y + 180.0).rem_euclid(360.0) - 180.0);
            *state
                .yaw_override
                .write()
                .unwrap_or_else(|e| e.into_inner()) = y;
            // The weight track reads this one for the next time-grid points.
            *state
                .controls
                .yaw_override
                .write()
                .unwrap_or_else(|e| e.into_inner()) = y;
            Ok(json!({"ok": true, "yaw_deg": y}))
        }
        Command::Pause(on) => {
            state.set_paused(on);
            Ok(json!({"ok": true, "paused": on}))
        }
    }
}

fn json_body<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, Response> {
    serde_json::from_slice(body).map_err(|e| {
        let msg = e.to_string();
        // serde names the offending key in its message (`unknown field `x``, `missing field `y``).
        let field = msg
            .split('`')
            .nth(1)
            .filter(|_| msg.contains("field"))
            .unwrap_or("body")
            .to_owned();
        error(
            StatusCode::BAD_REQUEST,
            json!({"error": format!("request body: {msg}"), "field": field}),
        )
    })
}

fn respond(r: Result<serde_json::Value, (StatusCode, serde_json::Value)>) -> Response {
    match r {
        Ok(v) => axum::Json(v).into_response(),
        Err((c, v)) => error(c, v),
    }
}

async fn post_edits(
    State(app): State<App>,
    headers: HeaderMap,
    RawQuery(q): RawQuery,
    body: axum::body::Bytes,
) -> Response {
    if !app.authorized(&headers, q.as_deref()) {
        return unauthorized();
    }
    match json_body::<EditsBody>(&body) {
        Ok(b) => respond(apply(&app.state, Command::Edits(b.edits))),
        Err(r) => r,
    }
}

async fn post_rotation(
    State(app): State<App>,
    headers: HeaderMap,
    RawQuery(q): RawQuery,
    body: axum::body::Bytes,
) -> Response {
    if !app.authorized(&headers, q.as_deref()) {
        return unauthorized();
    }
    match json_body::<RotationBody>(&body) {
        Ok(b) => respond(apply(&app.state, Command::Rotation(b.yaw_deg))),
        Err(r) => r,
    }
}

async fn pause(State(app): State<App>, headers: HeaderMap, RawQuery(q): RawQuery) -> Response {
    if !app.authorized(&headers, q.as_deref()) {
        return unauthorized();
    }
    respond(apply(&app.state, Command::Pause(true)))
}

async fn resume(State(app): State<App>, headers: HeaderMap, RawQuery(q): RawQuery) -> Response {
    if !app.authorized(&headers, q.as_deref()) {
        return unauthorized();
    }
    respond(apply(&app.state, Command::Pause(false)))
}

async fn edit_file(State(app): State<App>) -> Response {
    (
        [
            (header::CONTENT_TYPE, "application/toml; charset=utf-8"),
            (
                header::CONTENT_DISPOSITION,
                "attachment; filename=\"live-edits.toml\"",
            ),
        ],
        app.state.edit_file().to_toml(),
    )
        .into_response()
}

async fn frame_png(State(app): State<App>) -> Response {
    match app.state.preview_png() {
        Some((step, png)) => (
            [
                (header::CONTENT_TYPE, "image/png".to_owned()),
                (header::CACHE_CONTROL, "no-store".to_owned()),
                (
                    header::HeaderName::from_static("x-relume-step"),
                    step.to_string(),
                ),
            ],
            png.as_ref().clone(),
        )
            .into_response(),
        None => error(
            StatusCode::NOT_FOUND,
            json!({"error": "no frame yet (the preview hook has not delivered one)"}),
        ),
    }
}

async fn em_png(State(app): State<App>) -> Response {
    match &app.state.em_png {
        Some(png) => ([(header::CONTENT_TYPE, "image/png")], png.clone()).into_response(),
        None => error(StatusCode::NOT_FOUND, json!({"error": "no EM"})),
    }
}

async fn ws(
    State(app): State<App>,
    headers: HeaderMap,
    RawQuery(q): RawQuery,
    upgrade: WebSocketUpgrade,
) -> Response {
    let authed = app.authorized(&headers, q.as_deref());
    upgrade
        .max_message_size(MAX_BODY)
        .on_upgrade(move |socket| ws_session(app, socket, authed))
}

#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
enum WsIn {
    Edits { edits: Vec<serde_json::Value> },
    Rotation { yaw_deg: Option<f64> },
    Pause,
    Resume,
}

/// One WebSocket client: status every 250 ms, the newest frame when it changes (never a backlog:
/// a slow client just sees fewer frames), and commands in.
async fn ws_session(app: App, mut socket: WebSocket, authed: bool) {
    let mut status_tick = tokio::time::interval(Duration::from_millis(250));
    let mut frame_tick = tokio::time::interval(Duration::from_millis(50));
    status_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    frame_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut sent_step: Option<u64> = None;
    loop {
        let out: Option<Message> = tokio::select! {
            _ = status_tick.tick() => {
                let mut v = serde_json::to_value(app.state.status()).unwrap_or_default();
                v["type"] = json!("status");
                Some(Message::Text(v.to_string().into()))
            }
            _ = frame_tick.tick() => {
                let step = app.state.preview_step();
                if step.is_some() && step != sent_step {
                    app.state.preview_png().map(|(s, png)| {
                        sent_step = Some(s);
                        Message::Binary(png.as_ref().clone().into())
                    })
                } else {
                    None
                }
            }
            msg = socket.recv() => match msg {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
                Some(Ok(Message::Text(t))) => Some(Message::Text(ws_command(&app, authed, t.as_str()).to_string().into())),
                Some(Ok(_)) => None,
            },
        };
        if let Some(m) = out {
            if socket.send(m).await.is_err() {
                break;
            }
        }
    }
}

fn ws_command(app: &App, authed: bool, text: &str) -> serde_json::Value {
    if !authed {
        return json!({"type": "error", "status": 401, "field": "token", "error": "this WebSocket was opened without the token (`/ws?token=TOKEN`): read-only"});
    }
    let cmd = match serde_json::from_str::<WsIn>(text) {
        Ok(WsIn::Edits { edits }) => Command::Edits(edits),
        Ok(WsIn::Rotation { yaw_deg }) => Command::Rotation(yaw_deg),
        Ok(WsIn::Pause) => Command::Pause(true),
        Ok(WsIn::Resume) => Command::Pause(false),
        Err(e) => {
            return json!({"type": "error", "status": 400, "field": "message", "error": e.to_string()})
        }
    };
    match apply(&app.state, cmd) {
        Ok(mut v) => {
            v["type"] = json!("ack");
            v
        }
        Err((c, mut v)) => {
            v["type"] = json!("error");
            v["status"] = json!(c.as_u16());
            v
        }
    }
}

/// The control state for a run file: its lights, whether it has an SH weight, its EM thumbnail
/// and its own edits (shown until a client replaces them).
///
/// # Errors
/// The run file, stage, condition set, EM or an edit cannot be read.
pub fn state_for_run(
    run: &RunFile,
    ov: &Overrides,
    controls: Arc<LiveControls>,
) -> anyhow::Result<ControlState> {
    use crate::edits::KeyedEdit;
    let stage = crate::stage::load_stage(&run.basis.stage)?;
    let set = crate::stage::SetSpec::load(&run.basis.conditions)?.build(&stage);
    let mut initial = Vec::new();
    if let Some(f) = &run.edit_file {
        initial.extend(crate::edits::EditFile::load(f)?.edits);
    }
    for e in &run.edits {
        initial.push(KeyedEdit {
            t: e.t,
            edit: e.to_edit().map_err(|m| anyhow::anyhow!("edits: {m}"))?,
        });
    }
    for s in &ov.edits {
        initial.push(KeyedEdit {
            t: None,
            edit: crate::edits::parse_edit_spec(s)?,
        });
    }
    let mut st = ControlState::new(controls, &set.lights, set.sh_order.is_some(), initial);
    let em = match (&run.env.file, run.env.sequence.first()) {
        (Some(p), _) | (None, Some(crate::process::SequenceEntry { file: p, .. })) => {
            // The run's own EM or an error: never another map's thumbnail.
            crate::envmap::io::load(p, &Default::default())
                .map(|(m, _)| m)
                .map_err(|e| anyhow::anyhow!("the run's EM {}: {e}", p.display()))?
        }
        _ => crate::method::procedural_em(256),
    };
    st.set_em(&em);
    Ok(st)
}

/// `relume process RUN.toml --control ADDR` (`IP:PORT`, or a bare port for loopback): starts the control server on `addr` (prints the page's
/// URL with a fresh token to stderr), runs the pipeline with the server's live controls, and stops
/// the server when the run ends (printing the live edits as an edit file if a client changed them).
///
/// # Errors
/// A bad address or run file, a bind failure, or the run's error.
pub fn run_with_control(
    run_file_path: &Path,
    overrides: Overrides,
    addr: &str,
) -> anyhow::Result<()> {
    // A bare port means loopback.
    let addr: SocketAddr = match addr.parse::<u16>() {
        Ok(port) => SocketAddr::from(([127, 0, 0, 1], port)),
        Err(_) => addr.parse().map_err(|_| ControlError::BadAddr {
            addr: addr.to_owned(),
        })?,
    };
    let run = RunFile::load(run_file_path)?;
    let controls = overrides.controls.clone().unwrap_or_default();
    let state = Arc::new(state_for_run(&run, &overrides, controls.clone())?);
    let server = serve(addr, state.clone(), None)?;
    eprintln!("relume control: {}", server.url());
    // Preview: every relit frame is offered to the server (it keeps at most one, every 50 ms).
    {
        let st = state.clone();
        *controls.on_frame.write().unwrap_or_else(|e| e.into_inner()) =
            Some(Arc::new(move |step, img| st.offer_frame(step, img)));
    }
    let stop = relume_pipeline::run::StopFlag::new();
    stop.install_signal_handlers()?;
    // A paused run would hold its workers through a stop request: release them.
    let watcher = {
        let (stop, controls) = (stop.clone(), controls.clone());
        std::thread::spawn(move || {
            while !stop.is_stopped() {
                std::thread::sleep(Duration::from_millis(50));
            }
            controls
                .paused
                .store(false, std::sync::atomic::Ordering::Relaxed);
        })
    };
    let ov = Overrides {
        controls: Some(controls),
        ..overrides
    };
    let result = build_and_run(run, run_file_path, &ov, stop.clone());
    drop(ov);
    stop.stop();
    let _ = watcher.join();
    let outcome = result?;
    eprintln!("{}", crate::process::summary_table(&outcome.summary));
    state.set_summary(outcome.summary);
    if state.edits_version() > 0 {
        eprintln!(
            "# live edits at the end of the run (save as an edit file to replay):\n{}",
            state.edit_file().to_toml()
        );
    }
    server.shutdown();
    Ok(())
}
