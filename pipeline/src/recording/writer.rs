//! [`RecordingWriter`]: writes a recording directory frame by frame (EXR frames, the fast file,
//! and the manifest last, atomically), every I/O error naming the file it was writing.

use super::exr_frames::write_exr_frame;
use super::fast::{f16_bytes, fast_header, record_header};
use super::manifest::check_meta;
use super::{
    exr_file_name, validate_manifest, ConditionInfo, Manifest, ManifestFrame, RecordingError,
    FAST_FILE, FORMAT_NAME, FORMAT_VERSION, MANIFEST_FILE,
};
use crate::frame::FrameMeta;
use crate::image::{Image, Layout, Sample};
use crate::util::write_atomic;
use half::f16;
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// What a recording holds, given to [`RecordingWriter::create`].
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingMeta {
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Capture frame rate.
    pub fps: f64,
    /// Condition names, one per condition of a cycle.
    pub conditions: Vec<String>,
    /// Tracking-frame period, if any.
    pub tracking_period: Option<u32>,
    /// Write one EXR per frame.
    pub write_exr: bool,
    /// Write the fast-replay file.
    pub write_fast: bool,
}

/// Writes a recording directory. Frames must be pushed in index order, one after another.
pub struct RecordingWriter {
    dir: PathBuf,
    manifest: Manifest,
    fast: Option<BufWriter<File>>,
    scratch: Vec<f16>,
    write_exr: bool,
    finished: bool,
}

impl RecordingWriter {
    /// Creates `dir` (if needed) and starts a recording there. Fails if `dir` already holds a
    /// `manifest.json`.
    pub fn create(dir: impl AsRef<Path>, meta: RecordingMeta) -> Result<Self, RecordingError> {
        let dir = dir.as_ref().to_path_buf();
        let mpath = dir.join(MANIFEST_FILE);
        let manifest = Manifest {
            format: FORMAT_NAME.into(),
            version: FORMAT_VERSION,
            width: meta.width,
            height: meta.height,
            fps: meta.fps,
            conditions: meta
                .conditions
                .iter()
                .map(|n| ConditionInfo { name: n.clone() })
                .collect(),
            tracking_period: meta.tracking_period,
            fast_file: meta.write_fast.then(|| FAST_FILE.to_string()),
            frames: Vec::new(),
        };
        check_meta(&mpath, &manifest)?;
        if !meta.write_exr && !meta.write_fast {
            return Err(RecordingError::field(
                &mpath,
                "write_exr/write_fast",
                "false/false",
                "at least one of them true",
            ));
        }
        std::fs::create_dir_all(&dir).map_err(RecordingError::io(&dir))?;
        if mpath.exists() {
            return Err(RecordingError::Io {
                path: mpath,
                source: io::Error::new(
                    io::ErrorKind::AlreadyExists,
                    "a recording is already there; choose an empty directory",
                ),
            });
        }
        let fast = if meta.write_fast {
            let fpath = dir.join(FAST_FILE);
            let mut w = BufWriter::with_capacity(
                1 << 20,
                File::create(&fpath).map_err(RecordingError::io(&fpath))?,
            );
            w.write_all(&fast_header(meta.width, meta.height, 0, meta.fps))
                .map_err(RecordingError::io(&fpath))?;
            Some(w)
        } else {
            None
        };
        Ok(Self {
            dir,
            manifest,
            fast,
            scratch: Vec::new(),
            write_exr: meta.write_exr,
            finished: false,
        })
    }

    /// The directory being written.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Number of frames pushed so far.
    pub fn len(&self) -> usize {
        self.manifest.frames.len()
    }

    /// Whether no frame was pushed yet.
    pub fn is_empty(&self) -> bool {
        self.manifest.frames.is_empty()
    }

    /// Appends one frame. Its index must be the previous one plus 1, its timestamp larger, its
    /// size the recording's and its label valid.
    pub fn push<T: Sample>(
        &mut self,
        meta: &FrameMeta,
        image: &Image<T>,
    ) -> Result<(), RecordingError> {
        let (w, h) = (self.manifest.width as usize, self.manifest.height as usize);
        let file = exr_file_name(meta.index);
        let fpath = self.dir.join(&file);
        if (image.width(), image.height()) != (w, h) {
            return Err(RecordingError::SizeMismatch {
                path: fpath,
                frame: meta.index,
                expected: (w, h),
                found: (image.width(), image.height()),
            });
        }
        self.manifest.frames.push(ManifestFrame {
            index: meta.index,
            timestamp: meta.timestamp,
            condition: meta.label,
            file: self.write_exr.then(|| file.clone()),
        });
        let mpath = self.dir.join(MANIFEST_FILE);
        // Validate incrementally: only the new entry can be wrong.
        let check = {
            let start = self
                .manifest
                .frames
                .len()
                .saturating_sub(2 + 2 * self.period());
            let tail = Manifest {
                frames: self.manifest.frames[start..].to_vec(),
                ..self.manifest_head()
            };
            validate_manifest(&mpath, &tail)
        };
        if let Err(e) = check {
            self.manifest.frames.pop();
            return Err(e);
        }
        // Planar f16 samples.
        self.scratch.resize(w * h * 3, f16::ZERO);
        if image.layout() == Layout::Planar {
            for (d, s) in self.scratch.iter_mut().zip(image.data()) {
                *d = f16::from_f32(s.to_f32());
            }
        } else {
            for (i, px) in image.data().chunks_exact(3).enumerate() {
                for (c, v) in px.iter().enumerate() {
                    self.scratch[c * w * h + i] = f16::from_f32(v.to_f32());
                }
            }
        }
        if self.write_exr {
            write_exr_frame(&fpath, meta.index, w, h, &self.scratch, self.manifest.fps)?;
        }
        if let Some(fw) = &mut self.fast {
            let fast_path = self.dir.join(FAST_FILE);
            let rec = record_header(meta);
            fw.write_all(&rec)
                .and_then(|_| fw.write_all(&f16_bytes(&self.scratch)))
                .map_err(RecordingError::io(&fast_path))?;
        }
        Ok(())
    }

    fn period(&self) -> usize {
        self.manifest
            .tracking_period
            .map_or(self.manifest.conditions.len(), |t| t as usize)
    }

    fn manifest_head(&self) -> Manifest {
        Manifest {
            frames: Vec::new(),
            ..self.manifest.clone_head()
        }
    }

    /// Finishes the fast file's header and writes `manifest.json` (atomically). Returns the
    /// manifest written.
    pub fn finish(mut self) -> Result<Manifest, RecordingError> {
        self.finish_inner()?;
        let head = self.manifest.clone_head();
        Ok(std::mem::replace(&mut self.manifest, head))
    }

    fn finish_inner(&mut self) -> Result<(), RecordingError> {
        if self.finished {
            return Ok(());
        }
        self.finished = true;
        if let Some(mut fw) = self.fast.take() {
            let fast_path = self.dir.join(FAST_FILE);
            (|| {
                fw.flush()?;
                let mut f = fw.into_inner().map_err(|e| e.into_error())?;
                f.seek(SeekFrom::Start(0))?;
                f.write_all(&fast_header(
                    self.manifest.width,
                    self.manifest.height,
                    self.manifest.frames.len() as u64,
                    self.manifest.fps,
                ))?;
                f.flush()
            })()
            .map_err(RecordingError::io(&fast_path))?;
        }
        let mpath = self.dir.join(MANIFEST_FILE);
        let json = serde_json::to_vec_pretty(&self.manifest).map_err(|e| {
            RecordingError::ManifestParse {
                path: mpath.clone(),
                source: e,
            }
        })?;
        write_atomic(&mpath, RecordingError::io_at, |w| {
            w.write_all(&json).map_err(RecordingError::io(&mpath))
        })
    }
}

/// Writes a synthetic recording to `dir` (benchmarks, the report's cost sections): `frames`
/// planar f16 frames of `meta`'s size, frame `k` labelled `label(k)`, sample `i` of it
/// `value(k, i)`, at timestamps `k / fps`. Returns the manifest written.
///
/// # Errors
/// As [`RecordingWriter::create`], [`RecordingWriter::push`] and [`RecordingWriter::finish`].
pub fn write_synthetic(
    dir: impl AsRef<Path>,
    meta: RecordingMeta,
    frames: u64,
    label: impl Fn(u64) -> crate::frame::Label,
    value: impl Fn(u64, usize) -> f32,
) -> Result<Manifest, RecordingError> {
    let (w, h, fps) = (meta.width as usize, meta.height as usize, meta.fps);
    let mut wr = RecordingWriter::create(dir, meta)?;
    let mut img: Image<f16> = Image::new(w, h, Layout::Planar);
    for k in 0..frames {
        for (i, v) in img.data_mut().iter_mut().enumerate() {
            *v = f16::from_f32(value(k, i));
        }
        wr.push(
            &FrameMeta {
                index: k,
                timestamp: k as f64 / fps,
                label: label(k),
            },
            &img,
        )?;
    }
    wr.finish()
}

/// A synthetic fast-form recording that cycles through `conditions` (frame `k` is condition
/// `k mod N`), `cycles` times, at 1000 fps, with the benchmarks' sample pattern
/// `((7 i + 13 k) mod 1000) / 1000` (`benches/pipeline_e2e.rs`, `tests/allocations/steady_streaming.rs`).
///
/// # Errors
/// As [`write_synthetic`].
pub fn write_cycling(
    dir: impl AsRef<Path>,
    (width, height): (u32, u32),
    conditions: Vec<String>,
    cycles: u64,
) -> Result<Manifest, RecordingError> {
    let n = conditions.len() as u64;
    let meta = RecordingMeta {
        width,
        height,
        fps: 1000.0,
        conditions,
        tracking_period: None,
        write_exr: false,
        write_fast: true,
    };
    write_synthetic(
        dir,
        meta,
        cycles * n,
        |k| crate::frame::Label::Condition((k % n.max(1)) as u32),
        |k, i| ((i as u64 * 7 + k * 13) % 1000) as f32 / 1000.0,
    )
}
