//! Recording format tests: write → open → read gives identical frames (EXR and fast form), the
//! manifest round-trips through JSON, and bad manifests fail with errors naming frame and field.

use half::f16;
use relume_pipeline::recording::{self, ReplayForm};
use relume_pipeline::{
    BufferPool, FrameMeta, Image, Label, Layout, Manifest, Recording, RecordingError,
    RecordingMeta, RecordingWriter,
};
use std::path::Path;

fn meta(n: usize, t: Option<u32>, exr: bool, fast: bool) -> RecordingMeta {
    RecordingMeta {
        width: 7,
        height: 5,
        fps: 600.0,
        conditions: (0..n).map(|i| format!("c{i}")).collect(),
        tracking_period: t,
        write_exr: exr,
        write_fast: fast,
    }
}

fn frame(i: u64) -> Image<f32> {
    let mut img = Image::<f32>::new(7, 5, Layout::Interleaved);
    for y in 0..5 {
        for x in 0..7 {
            img.set(
                x,
                y,
                [
                    i as f32 + x as f32 * 0.25,
                    y as f32 * 0.5,
                    -(i as f32) * 0.125,
                ],
            );
        }
    }
    img
}

fn write(dir: &Path, n: usize, t: Option<u32>, frames: u64, exr: bool, fast: bool) -> Manifest {
    let mut w = RecordingWriter::create(dir, meta(n, t, exr, fast)).unwrap();
    for i in 0..frames {
        let label = recording::schedule_label(i, n, t);
        let m = FrameMeta {
            index: i,
            timestamp: i as f64 / 600.0,
            label,
        };
        w.push(&m, &frame(i)).unwrap();
    }
    w.finish().unwrap()
}

#[test]
fn round_trip_exr_and_fast_give_identical_frames() {
    let dir = tempfile::tempdir().unwrap();
    let written = write(dir.path(), 3, Some(4), 10, true, true);
    let rec = Recording::open(dir.path()).unwrap();
    assert_eq!(rec.manifest(), &written);
    assert!(rec.has_fast());
    assert_eq!(rec.len(), 10);
    let pool = BufferPool::<f16>::new(4);
    for k in 0..10 {
        let (m_exr, exr) = rec.read_frame(k, ReplayForm::Exr, &pool).unwrap();
        let (m_fast, fast) = rec.read_frame(k, ReplayForm::Fast, &pool).unwrap();
        assert_eq!(m_exr, m_fast);
        assert_eq!(m_exr.label, recording::schedule_label(k as u64, 3, Some(4)));
        assert_eq!(exr, fast, "frame {k}: EXR and fast form differ");
        let mut want = Image::<f16>::new(7, 5, Layout::Planar);
        want.copy_from(&frame(k as u64)).unwrap();
        assert_eq!(fast, want, "frame {k} differs from what was written");
    }
    assert!(dir.path().join("frame.000009.exr").exists());
    assert!(rec.read_frame(10, ReplayForm::Auto, &pool).is_err());
}

/// zero-copy replay: a fast-form frame views the memory map (no pool buffer, no copy);
/// writing to it copies it first, so the mapped samples, and the next read of that frame, stay
/// as recorded.
#[test]
fn fast_replay_hands_out_views_that_copy_on_write() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 3, None, 6, false, true);
    let rec = Recording::open(dir.path()).unwrap();
    let pool = BufferPool::<f16>::new(4);
    let mut want = Image::<f16>::new(7, 5, Layout::Planar);
    want.copy_from(&frame(2)).unwrap();
    let (_, mut f) = rec.read_frame(2, ReplayForm::Fast, &pool).unwrap();
    assert!(f.is_view() && !f.is_pooled(), "{f:?}");
    assert_eq!(pool.stats().allocations, 0, "a view takes no pool buffer");
    assert_eq!(f, want);
    assert_eq!(
        rec.fast_samples(2).unwrap(),
        bytemuck::cast_slice::<f16, u8>(want.data())
    );
    let c = f.clone();
    assert!(
        c.is_view() && c.data().as_ptr() == f.data().as_ptr(),
        "a view clones as a view"
    );
    f.set(0, 0, [9.0, 9.0, 9.0]);
    assert!(!f.is_view());
    assert_eq!(f.get(0, 0), [9.0; 3]);
    let n = 7 * 5;
    for (i, (a, b)) in f.data().iter().zip(want.data()).enumerate() {
        if i % n != 0 {
            assert_eq!(a, b, "sample {i}: the rest is copied");
        }
    }
    let (_, again) = rec.read_frame(2, ReplayForm::Fast, &pool).unwrap();
    assert_eq!(again, want, "the mapped samples did not change");
    // A view outlives the recording that made it (it holds the map).
    drop(rec);
    assert_eq!(again, want);
}

#[test]
fn fast_only_and_exr_only_recordings_open() {
    let dir = tempfile::tempdir().unwrap();
    let m = write(dir.path(), 2, None, 4, false, true);
    assert!(m.frames.iter().all(|f| f.file.is_none()));
    let rec = Recording::open(dir.path()).unwrap();
    let pool = BufferPool::<f16>::new(4);
    assert!(rec.read_frame(0, ReplayForm::Exr, &pool).is_err());
    rec.read_frame(3, ReplayForm::Auto, &pool).unwrap();

    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 2, None, 4, true, false);
    let rec = Recording::open(dir.path()).unwrap();
    assert!(!rec.has_fast());
    assert!(rec.read_frame(0, ReplayForm::Fast, &pool).is_err());
    rec.read_frame(3, ReplayForm::Auto, &pool).unwrap();
}

#[test]
fn manifest_round_trips_through_json() {
    let dir = tempfile::tempdir().unwrap();
    let m = write(dir.path(), 2, Some(3), 6, false, true);
    let text = std::fs::read_to_string(dir.path().join("manifest.json")).unwrap();
    assert!(text.contains("\"condition\": \"tracking\""), "{text}");
    let back: Manifest = serde_json::from_str(&text).unwrap();
    assert_eq!(back, m);
    assert_eq!(
        serde_json::to_string(&back).unwrap(),
        serde_json::to_string(&m).unwrap()
    );
}

/// Writes a good recording, lets `edit` change the manifest JSON, and opens it.
fn open_edited(edit: impl FnOnce(&mut serde_json::Value)) -> RecordingError {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 2, None, 6, true, false);
    let p = dir.path().join("manifest.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
    Recording::open(dir.path()).unwrap_err()
}

#[test]
fn bad_manifests_fail_with_errors_naming_frame_and_field() {
    let e = open_edited(|v| v["frames"][3]["condition"] = 5.into());
    assert!(
        matches!(
            e,
            RecordingError::UnknownCondition {
                frame: 3,
                condition: 5,
                count: 2,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("frame 3"), "{e}");

    let e = open_edited(|v| {
        v["frames"].as_array_mut().unwrap().remove(2);
    });
    assert!(
        matches!(
            e,
            RecordingError::SkippedIndex {
                position: 2,
                expected: 2,
                found: 3,
                ..
            }
        ),
        "{e}"
    );

    let e = open_edited(|v| {
        let f = v["frames"][1].clone();
        v["frames"].as_array_mut().unwrap().insert(2, f);
    });
    assert!(
        matches!(
            e,
            RecordingError::DuplicateIndex {
                position: 2,
                found: 1,
                ..
            }
        ),
        "{e}"
    );

    let e = open_edited(|v| v["frames"][2]["exposure"] = 1.into());
    assert!(matches!(e, RecordingError::ManifestParse { .. }), "{e}");
    assert!(e.to_string().contains("exposure"), "{e}");

    let e = open_edited(|v| v["fps"] = (-1.0).into());
    assert!(e.to_string().contains("`fps`"), "{e}");

    let e = open_edited(|v| v["version"] = 7.into());
    assert!(
        matches!(e, RecordingError::UnsupportedVersion { found: 7, .. }),
        "{e}"
    );

    let e = open_edited(|v| v["frames"][4]["timestamp"] = 0.0.into());
    assert!(e.to_string().contains("frames[4].timestamp"), "{e}");

    let e = open_edited(|v| v["frames"][3]["condition"] = 0.into());
    assert!(
        matches!(e, RecordingError::ScheduleViolation { frame: 3, .. }),
        "{e}"
    );

    let e = open_edited(|v| v["width"] = 8.into());
    assert!(
        matches!(
            e,
            RecordingError::SizeMismatch {
                frame: 0,
                expected: (8, 5),
                found: (7, 5),
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("frame.000000.exr"), "{e}");

    let e = open_edited(|v| v["frames"][1]["file"] = "../x.exr".into());
    assert!(e.to_string().contains("frames[1].file"), "{e}");
}

#[test]
fn writer_rejects_bad_frames_and_truncated_fast_files_are_caught() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = RecordingWriter::create(dir.path(), meta(2, None, false, true)).unwrap();
    let m = |i: u64, label| FrameMeta {
        index: i,
        timestamp: i as f64,
        label,
    };
    w.push(&m(0, Label::Condition(0)), &frame(0)).unwrap();
    let e = w.push(&m(2, Label::Condition(1)), &frame(2)).unwrap_err();
    assert!(matches!(e, RecordingError::SkippedIndex { .. }), "{e}");
    let e = w.push(&m(1, Label::Condition(7)), &frame(1)).unwrap_err();
    assert!(
        matches!(e, RecordingError::UnknownCondition { frame: 1, .. }),
        "{e}"
    );
    let e = w
        .push(
            &m(1, Label::Condition(1)),
            &Image::<f32>::new(3, 3, Layout::Planar),
        )
        .unwrap_err();
    assert!(
        matches!(e, RecordingError::SizeMismatch { frame: 1, .. }),
        "{e}"
    );
    w.push(&m(1, Label::Condition(1)), &frame(1)).unwrap();
    w.finish().unwrap();
    assert!(RecordingWriter::create(dir.path(), meta(2, None, false, true)).is_err());

    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(dir.path().join("frames.rlf"))
        .unwrap();
    let len = f.metadata().unwrap().len();
    f.set_len(len - 2).unwrap();
    let e = Recording::open(dir.path()).unwrap_err();
    assert!(matches!(e, RecordingError::FastFile { .. }), "{e}");
    assert!(e.to_string().contains("frames.rlf"), "{e}");
}

/// Writing a recording whose directory vanished, or under a regular file, fails with errors that
/// name the file being written.
#[test]
fn io_errors_name_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let plain = dir.path().join("plain-file");
    std::fs::write(&plain, b"x").unwrap();
    let e = RecordingWriter::create(plain.join("take"), meta(2, None, true, true))
        .err()
        .expect("a directory under a regular file");
    assert!(
        matches!(&e, RecordingError::Io { path, .. } if path.starts_with(&plain)),
        "{e:?}"
    );
    assert!(e.to_string().contains("plain-file"), "{e}");

    // The EXR frame of a push into a directory that is gone.
    let take = dir.path().join("take-exr");
    let mut w = RecordingWriter::create(&take, meta(2, None, true, false)).unwrap();
    std::fs::remove_dir_all(&take).unwrap();
    let m = FrameMeta {
        index: 0,
        timestamp: 0.0,
        label: Label::Condition(0),
    };
    let e = w.push(&m, &frame(0)).unwrap_err();
    let want = take.join(recording::exr_file_name(0));
    assert!(
        matches!(&e, RecordingError::Io { path, .. } if *path == want),
        "{e:?}"
    );
    assert!(e.to_string().contains("frame.000000.exr"), "{e}");

    // The manifest at finish.
    let take = dir.path().join("take-fast");
    let mut w = RecordingWriter::create(&take, meta(2, None, false, true)).unwrap();
    w.push(&m, &frame(0)).unwrap();
    std::fs::remove_dir_all(&take).unwrap();
    let e = w.finish().unwrap_err();
    assert!(
        matches!(&e, RecordingError::Io { path, .. } if path.starts_with(&take)),
        "{e:?}"
    );
    let msg = e.to_string();
    assert!(msg.contains("take-fast/"), "{msg}");
}
