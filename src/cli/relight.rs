//! `relume relight`: relight a directory of basis photographs against an EM, with edits.

use anyhow::{Context, Result};

/// The edits of `relume relight`: an edit file's, then every `--edit`.
pub(crate) fn edit_set(
    edits: &[String],
    edit_file: Option<&std::path::Path>,
) -> Result<crate::edits::EditSet> {
    let mut list = Vec::new();
    if let Some(f) = edit_file {
        list.extend(crate::edits::EditFile::load(f)?.edit_set().edits);
    }
    for e in edits {
        list.push(crate::edits::parse_edit_spec(e).with_context(|| format!("--edit {e}"))?);
    }
    Ok(crate::edits::EditSet::new(list))
}

/// `relume relight`: relight the photo directory, write the EXR (and a PNG), print the weights.
pub fn cmd_relight(
    args: crate::photos::RelightArgs,
    out: &std::path::Path,
    png: Option<&std::path::Path>,
    exposure: f32,
) -> Result<()> {
    let (img, x) = crate::photos::relight_dir(&args)?;
    img.write_exr(out)?;
    if let Some(p) = png {
        crate::image::Image::write_png_row(&[&img], 2f32.powf(exposure), p)?;
    }
    let w: Vec<String> = x.iter().map(|v| format!("{v:.3}")).collect();
    eprintln!(
        "wrote {} (weights after edits: [{}])",
        out.display(),
        w.join(", ")
    );
    Ok(())
}
