//! [`Recording`]: opens and validates a recording directory (manifest, fast file mapped) and reads
//! its frames in either stored form ([`ReplayForm`]).

use super::exr_frames::read_exr_frame;
use super::fast::check_fast;
use super::{
    validate_manifest, Manifest, ManifestFrame, RecordingError, FAST_FILE, FAST_HEADER_SIZE,
    FAST_RECORD_HEADER_SIZE, MANIFEST_FILE,
};
use crate::frame::FrameMeta;
use crate::image::{BufferPool, Frame, Layout};
use half::f16;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Which stored form replay reads frames from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReplayForm {
    /// The fast file if the recording has one, else the EXRs.
    #[default]
    Auto,
    /// The fast-replay file (error if absent).
    Fast,
    /// The EXR files (error if a frame has none).
    Exr,
}

/// An opened, validated recording.
pub struct Recording {
    dir: PathBuf,
    manifest: Manifest,
    fast: Option<Arc<memmap2::Mmap>>,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("dir", &self.dir)
            .field("frames", &self.manifest.frames.len())
            .field("fast", &self.fast.is_some())
            .finish()
    }
}

impl Recording {
    /// Opens `dir`, parses and validates `manifest.json`, checks that every EXR exists and has
    /// the manifest's size (header only), and maps the fast file and checks it against the
    /// manifest.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, RecordingError> {
        let dir = dir.as_ref().to_path_buf();
        let mpath = dir.join(MANIFEST_FILE);
        let text = std::fs::read(&mpath).map_err(RecordingError::io(&mpath))?;
        let manifest: Manifest =
            serde_json::from_slice(&text).map_err(|source| RecordingError::ManifestParse {
                path: mpath.clone(),
                source,
            })?;
        validate_manifest(&mpath, &manifest)?;
        let (w, h) = (manifest.width as usize, manifest.height as usize);
        for f in &manifest.frames {
            if let Some(file) = &f.file {
                let p = dir.join(file);
                let meta = exr::meta::MetaData::read_from_file(&p, false).map_err(|e| match e {
                    exr::error::Error::Io(source) => RecordingError::Io {
                        path: p.clone(),
                        source,
                    },
                    source => RecordingError::Exr {
                        path: p.clone(),
                        frame: f.index,
                        source,
                    },
                })?;
                let size = meta
                    .headers
                    .first()
                    .map(|hd| (hd.layer_size.width(), hd.layer_size.height()))
                    .unwrap_or((0, 0));
                if size != (w, h) {
                    return Err(RecordingError::SizeMismatch {
                        path: p,
                        frame: f.index,
                        expected: (w, h),
                        found: size,
                    });
                }
            }
        }
        let fast = match &manifest.fast_file {
            None => None,
            Some(name) => {
                let p = dir.join(name);
                let file = File::open(&p).map_err(RecordingError::io(&p))?;
                // SAFETY: the file is opened read-only; a recording is not modified while it is
                // replayed (documented in RECORDING.md). All access goes through bounds checks.
                let map = unsafe { memmap2::Mmap::map(&file) }.map_err(RecordingError::io(&p))?;
                check_fast(&p, &map, &manifest)?;
                Some(Arc::new(map))
            }
        };
        Ok(Self {
            dir,
            manifest,
            fast,
        })
    }

    /// The recording directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
    /// The validated manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.manifest.frames.len()
    }
    /// Whether the recording has no frames.
    pub fn is_empty(&self) -> bool {
        self.manifest.frames.is_empty()
    }
    /// Whether the fast-replay file is present.
    pub fn has_fast(&self) -> bool {
        self.fast.is_some()
    }

    /// Metadata of the frame at `position` (0-based within the recording).
    pub fn frame_meta(&self, position: usize) -> Option<FrameMeta> {
        self.manifest.frames.get(position).map(ManifestFrame::meta)
    }

    /// The raw planar f16 samples of the frame at `position`, straight from the mapped fast file
    /// (no copy). `None` without a fast file.
    pub fn fast_samples(&self, position: usize) -> Option<&[u8]> {
        let map = self.fast.as_ref()?;
        let px = self.manifest.width as usize * self.manifest.height as usize * 3;
        let stride = FAST_RECORD_HEADER_SIZE + px * 2;
        let start = FAST_HEADER_SIZE + position * stride + FAST_RECORD_HEADER_SIZE;
        map.get(start..start + px * 2)
    }

    /// Reads the frame at `position` into a planar buffer from `pool`.
    pub fn read_frame(
        &self,
        position: usize,
        form: ReplayForm,
        pool: &BufferPool<f16>,
    ) -> Result<(FrameMeta, Frame), RecordingError> {
        let entry =
            self.manifest
                .frames
                .get(position)
                .ok_or_else(|| RecordingError::NoSuchFrame {
                    path: self.dir.clone(),
                    position,
                    count: self.manifest.frames.len(),
                })?;
        let use_fast = match form {
            ReplayForm::Auto => self.fast.is_some(),
            ReplayForm::Fast => true,
            ReplayForm::Exr => false,
        };
        let (w, h) = (self.manifest.width as usize, self.manifest.height as usize);
        if use_fast {
            let bytes = self
                .fast_samples(position)
                .ok_or_else(|| RecordingError::FastFile {
                    path: self.dir.join(FAST_FILE),
                    what: "the recording has no fast-replay file (fast_file is null)".into(),
                })?;
            // Zero-copy: the frame views the mapped samples (little-endian f16, the host's order
            // here); copied only if a stage writes to it.
            if cfg!(target_endian = "little") {
                if let Some(map) = &self.fast {
                    let start = bytes.as_ptr() as usize - map.as_ptr() as usize;
                    let shared: crate::image::SharedBytes = map.clone();
                    if let Some(img) = Frame::from_shared(w, h, Layout::Planar, shared, start) {
                        return Ok((entry.meta(), img));
                    }
                }
            }
            let mut img = pool.take(w, h, Layout::Planar);
            let dst = img.data_mut();
            if cfg!(target_endian = "little") {
                bytemuck::cast_slice_mut::<f16, u8>(dst).copy_from_slice(bytes);
            } else {
                for (d, b) in dst.iter_mut().zip(bytes.chunks_exact(2)) {
                    *d = f16::from_le_bytes([b[0], b[1]]);
                }
            }
            Ok((entry.meta(), img))
        } else {
            let file = entry
                .file
                .as_ref()
                .ok_or_else(|| RecordingError::InvalidField {
                    path: self.dir.join(MANIFEST_FILE),
                    field: format!("frames[{position}].file"),
                    value: "null".into(),
                    expected: "an EXR file name to replay from EXR".into(),
                })?;
            let p = self.dir.join(file);
            let img = read_exr_frame(&p, entry.index, pool)?;
            if (img.width(), img.height()) != (w, h) {
                return Err(RecordingError::SizeMismatch {
                    path: p,
                    frame: entry.index,
                    expected: (w, h),
                    found: (img.width(), img.height()),
                });
            }
            Ok((entry.meta(), img))
        }
    }
}
