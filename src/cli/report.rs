//! `relume report`: the accuracy-against-time report (Markdown and SVG plots).

use anyhow::Result;
use std::path::PathBuf;

/// Writes the report into `out` (`quick`: seconds instead of minutes; `only`: these sections).
pub fn cmd_report(out: PathBuf, quick: bool, only: Vec<String>) -> Result<()> {
    let s = crate::report::run_report(&crate::report::ReportArgs { out, quick, only })?;
    eprintln!("wrote {}", s.report.display());
    Ok(())
}
