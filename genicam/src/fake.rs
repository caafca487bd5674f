//! A GigE Vision camera on a local interface that serves given frames over the real protocol:
//! Aravis's fake GigE Vision camera (`ArvGvFakeCamera`, the library behind
//! `arv-fake-gv-camera-0.8`) with a fill callback that writes frame `k mod n` of the given
//! frames into the `k`-th buffer it sends, packed in whatever pixel format the client set.
//!
//! The fake camera's GenICam description lists only Mono8, Mono16, Bayer 8-bit and RGB8; the
//! description served here adds every [`FORMATS`] entry to its `PixelFormat` enumeration (the
//! register is a plain integer, and the fake camera sizes its payload from the format code's bit
//! count, so nothing else changes).

use crate::pixel::FORMATS;
use crate::{GenicamError, PixelFormat};
use aravis::glib::object::ObjectType;
use std::ffi::c_void;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Frames to serve: 16-bit codes (full scale 65535), one channel (mono, or a Bayer mosaic
/// already laid out), `width × height` each.
#[derive(Clone, Debug)]
pub struct FakeFrames {
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// The frames, served in order and then from the first again.
    pub frames: Vec<Vec<u16>>,
}

struct FillState {
    frames: FakeFrames,
    next: AtomicU64,
    scratch: Mutex<Vec<u8>>,
}

/// The fake camera, serving until dropped.
pub struct FakeGige {
    camera: Option<aravis::GvFakeCamera>,
    state: *mut FillState,
    _xml: std::path::PathBuf,
}

// SAFETY: `state` is only read through shared references (its mutable parts are atomics and a
// mutex) by the fake camera's thread, and freed in `drop` after that thread has stopped.
unsafe impl Send for FakeGige {}

/// The fill callback: frame `k mod n` into the `k`-th buffer.
///
/// # Safety
/// `data` is the `FillState` this module registered, alive while the camera runs; `buffer` is a
/// valid buffer the fake camera is filling.
unsafe extern "C" fn fill(
    buffer: *mut aravis_sys::ArvBuffer,
    data: *mut c_void,
    _exposure_us: u32,
    _gain: u32,
    pixel_format: u32,
) {
    // SAFETY: the caller's contract above.
    let state = unsafe { &*(data as *const FillState) };
    let Some(format) = PixelFormat::from_code(pixel_format) else {
        return;
    };
    // SAFETY: `buffer` is valid (the caller's contract).
    let (w, h) = unsafe {
        (
            aravis_sys::arv_buffer_get_image_width(buffer),
            aravis_sys::arv_buffer_get_image_height(buffer),
        )
    };
    let f = &state.frames;
    if (w as u32, h as u32) != (f.width, f.height) || f.frames.is_empty() {
        return;
    }
    let k = state.next.fetch_add(1, Ordering::Relaxed) as usize % f.frames.len();
    let shift = 16 - format.bits;
    let codes: Vec<u16> = f.frames[k].iter().map(|&c| c >> shift).collect();
    let mut bytes = state.scratch.lock().unwrap_or_else(|e| e.into_inner());
    bytes.clear();
    format.pack(&codes, &mut bytes);
    // The fake camera fills only a buffer of at least its payload, `w·h·bpp/8` with the bits
    // per pixel in bits 16..24 of the format code (the received size is not set yet here).
    let payload = w as usize * h as usize * ((pixel_format >> 16) & 0xFF) as usize / 8;
    // SAFETY: `buffer` is valid; Aravis returns its data pointer.
    let dst = unsafe { aravis_sys::arv_buffer_get_data(buffer, std::ptr::null_mut()) };
    if dst.is_null() {
        return;
    }
    let n = payload.min(bytes.len());
    // SAFETY: `dst` holds at least `payload` bytes, `n ≤ payload`, and `bytes` does not overlap
    // it.
    unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), dst, n) };
}

/// The fake camera's GenICam description with every relume pixel format in its enumeration, and
/// a GigE Vision link speed (`GevLinkSpeed`, Mbit/s), which the stock description lacks.
fn description(serial: &str, link_mbps: u32) -> Result<String, GenicamError> {
    let probe = aravis::FakeCamera::new(serial);
    let (xml, _) = probe.genicam_xml();
    let xml = xml.to_string();
    let anchor = "<pValue>PixelFormatRegister</pValue>";
    let at = xml.find(anchor).ok_or_else(|| GenicamError::Camera {
        camera: serial.into(),
        message: "the fake camera's description has no PixelFormat enumeration".into(),
    })?;
    let entries: String = FORMATS
        .iter()
        .filter(|f| !xml.contains(&format!("EnumEntry Name=\"{}\"", f.name)))
        .map(|f| {
            format!(
                "<EnumEntry Name=\"{}\" NameSpace=\"Standard\"><Value>{}</Value></EnumEntry>\n\t\t",
                f.name, f.code
            )
        })
        .collect();
    let xml = format!("{}{entries}{}", &xml[..at], &xml[at..]);
    let end = xml
        .rfind("</RegisterDescription>")
        .ok_or_else(|| GenicamError::Camera {
            camera: serial.into(),
            message: "the fake camera's description has no end".into(),
        })?;
    Ok(format!(
        "{}<Integer Name=\"GevLinkSpeed\" NameSpace=\"Standard\"><Value>{link_mbps}</Value></Integer>\n{}",
        &xml[..end],
        &xml[end..]
    ))
}

impl FakeGige {
    /// Starts a fake camera listening on `interface` (an address such as `127.0.0.1`) with
    /// serial number `serial`, losing `lost_ratio` of its stream packets (0 for none), on a
    /// declared gigabit link.
    ///
    /// # Errors
    /// The description cannot be written, or the camera cannot start on the interface.
    pub fn start(
        interface: &str,
        serial: &str,
        frames: FakeFrames,
        lost_ratio: f64,
    ) -> Result<Self, GenicamError> {
        Self::start_on_link(interface, serial, frames, lost_ratio, 1000)
    }

    /// [`FakeGige::start`] declaring a link of `link_mbps` Mbit/s (`GevLinkSpeed`).
    ///
    /// # Errors
    /// As [`FakeGige::start`].
    pub fn start_on_link(
        interface: &str,
        serial: &str,
        frames: FakeFrames,
        lost_ratio: f64,
        link_mbps: u32,
    ) -> Result<Self, GenicamError> {
        let err = |message: String| GenicamError::Camera {
            camera: format!("fake {serial} on {interface}"),
            message,
        };
        let xml = std::env::temp_dir().join(format!(
            "relume-fake-gige-{}-{serial}.xml",
            std::process::id()
        ));
        std::fs::write(&xml, description(serial, link_mbps)?)
            .map_err(|e| err(format!("{}: {e}", xml.display())))?;
        let camera = aravis::GvFakeCamera::new_full(
            Some(interface),
            Some(serial),
            Some(&xml.to_string_lossy()),
        );
        if !camera.is_running() {
            return Err(err("did not start (is the interface up?)".into()));
        }
        camera.set_gvsp_lost_ratio(lost_ratio);
        let fake = camera
            .fake_camera()
            .ok_or_else(|| err("no fake camera inside".into()))?;
        let (w, h) = (frames.width, frames.height);
        fake.write_register(0x100, w); // ARV_FAKE_CAMERA_REGISTER_WIDTH
        fake.write_register(0x104, h); // ARV_FAKE_CAMERA_REGISTER_HEIGHT
        let state = Box::into_raw(Box::new(FillState {
            frames,
            next: AtomicU64::new(0),
            scratch: Mutex::new(Vec::new()),
        }));
        // SAFETY: `fake` is a live ArvFakeCamera; `state` stays allocated until `drop`, which
        // first stops the camera's thread.
        unsafe {
            aravis_sys::arv_fake_camera_set_fill_pattern(
                fake.as_ptr(),
                Some(fill),
                state.cast::<c_void>(),
            );
        }
        Ok(Self {
            camera: Some(camera),
            state,
            _xml: xml,
        })
    }

    /// Frames filled so far (served, whether or not their packets arrived).
    #[must_use]
    pub fn served(&self) -> u64 {
        // SAFETY: `state` is alive until `drop`.
        unsafe { (*self.state).next.load(Ordering::Relaxed) }
    }
}

impl Drop for FakeGige {
    fn drop(&mut self) {
        // Dropping the camera joins its threads, so the callback no longer runs.
        self.camera = None;
        // SAFETY: allocated by `Box::into_raw` in `start`, and no thread uses it any more.
        drop(unsafe { Box::from_raw(self.state) });
        let _ = std::fs::remove_file(&self._xml);
    }
}
