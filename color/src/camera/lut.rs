//! One-dimensional transfer LUTs ([`Lut1d`]) read from Resolve/Adobe `.cube` files (`LUT_1D_SIZE`,
//! `DOMAIN_MIN`/`DOMAIN_MAX` or `LUT_1D_INPUT_RANGE`, `TITLE`, `#` comments) and OpenColorIO
//! `.spi1d` files (`Version 1`, `From a b`, `Length n`, `Components 1` or `3`, `{ … }`), checked
//! when read: sizes, finite entries, a domain with min < max, and entries non-decreasing per
//! channel (a decreasing step names the file, its line and both entries).

use super::CameraError;
use std::path::Path;

/// The largest LUT accepted (entries per channel): the `.cube` specification's limit for 1D LUTs.
pub const MAX_LUT_SIZE: usize = 65_536;

/// A 1D LUT, one curve per channel (a single-curve LUT applies the same curve to every channel),
/// sampled at `size` evenly spaced inputs over each channel's domain `[min, max]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Lut1d {
    /// Entries, `size × components`, interleaved by entry.
    values: Vec<f32>,
    /// 1 (one curve for all channels) or 3.
    components: usize,
    /// Input domain per channel.
    domain: [(f32, f32); 3],
    /// Where the LUT came from (a file name), for messages.
    origin: String,
}

/// Where one data line of a LUT file was: its 1-based line number and the entries it holds.
struct Row {
    line: usize,
    values: Vec<f32>,
}

impl Lut1d {
    /// Reads a LUT file, `.cube` or `.spi1d` by its extension (any case).
    ///
    /// # Errors
    /// [`CameraError::Io`] if the file cannot be read, [`CameraError::LutExtension`] for another
    /// extension, and the parse errors of [`Lut1d::parse_cube`] / [`Lut1d::parse_spi1d`], which
    /// name the file and the line.
    pub fn load(path: &Path) -> Result<Self, CameraError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let parse = match ext.as_deref() {
            Some("cube") => Self::parse_cube,
            Some("spi1d") => Self::parse_spi1d,
            _ => {
                return Err(CameraError::LutExtension {
                    path: path.to_path_buf(),
                })
            }
        };
        let text = std::fs::read_to_string(path).map_err(|source| CameraError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        parse(&text, &path.display().to_string())
    }

    /// Parses the text of a `.cube` 1D LUT; `origin` names it in errors (a file name).
    ///
    /// # Errors
    /// [`CameraError::Parse`] naming `origin` and the line for an unknown keyword, a 3D LUT, a
    /// malformed number or line, or a count of entries that is not `LUT_1D_SIZE`;
    /// [`CameraError::LutSize`], [`CameraError::LutDomain`], [`CameraError::LutValue`] and
    /// [`CameraError::NotMonotone`] for the checks of the LUT itself.
    pub fn parse_cube(text: &str, origin: &str) -> Result<Self, CameraError> {
        let mut size: Option<(usize, usize)> = None;
        let mut lo = ([0.0f32; 3], 0usize);
        let mut hi = ([1.0f32; 3], 0usize);
        let mut rows: Vec<Row> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let content = raw.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            let mut words = content.split_whitespace();
            let key = words.next().unwrap_or("");
            let starts_number = key
                .chars()
                .next()
                .is_some_and(|c| c.is_ascii_digit() || matches!(c, '-' | '+' | '.'));
            if starts_number {
                let values = numbers(content, origin, line)?;
                if values.len() != 3 {
                    return Err(parse_error(
                        origin,
                        line,
                        format!("{} values on a data line, expected 3", values.len()),
                    ));
                }
                rows.push(Row { line, values });
                continue;
            }
            if !rows.is_empty() {
                return Err(parse_error(
                    origin,
                    line,
                    format!("keyword `{key}` after the first data line"),
                ));
            }
            let rest = content[key.len()..].trim();
            match key {
                "TITLE" => {}
                "LUT_1D_SIZE" => size = Some((parse_size(rest, origin, line)?, line)),
                "DOMAIN_MIN" => lo = (three(rest, origin, line)?, line),
                "DOMAIN_MAX" => hi = (three(rest, origin, line)?, line),
                "LUT_1D_INPUT_RANGE" => {
                    let v = numbers(rest, origin, line)?;
                    if v.len() != 2 {
                        return Err(parse_error(
                            origin,
                            line,
                            format!("LUT_1D_INPUT_RANGE takes 2 values, found {}", v.len()),
                        ));
                    }
                    (lo, hi) = (([v[0]; 3], line), ([v[1]; 3], line));
                }
                "LUT_3D_SIZE" => {
                    return Err(parse_error(
                        origin,
                        line,
                        "a 3D LUT: a camera transfer is a 1D LUT (LUT_1D_SIZE)".into(),
                    ))
                }
                _ => {
                    return Err(parse_error(
                        origin,
                        line,
                        format!("unknown keyword `{key}`"),
                    ))
                }
            }
        }
        let Some((size, size_line)) = size else {
            return Err(parse_error(origin, 1, "no LUT_1D_SIZE line".into()));
        };
        let last = rows.last().map_or(size_line, |r| r.line);
        if rows.len() != size {
            return Err(parse_error(
                origin,
                last,
                format!("{} data lines, LUT_1D_SIZE says {size}", rows.len()),
            ));
        }
        let mut domain = [(0.0, 1.0); 3];
        for c in 0..3 {
            domain[c] = (lo.0[c], hi.0[c]);
        }
        Self::build(rows, 3, domain, origin, lo.1.max(hi.1))
    }

    /// Parses the text of an OpenColorIO `.spi1d` LUT; `origin` names it in errors.
    ///
    /// # Errors
    /// [`CameraError::Parse`] naming `origin` and the line for a missing or malformed header
    /// (`Version 1`, `From`, `Length`, `Components` 1 or 3), a malformed entry or a count of
    /// entries that is not `Length`; [`CameraError::LutSize`], [`CameraError::LutDomain`],
    /// [`CameraError::LutValue`] and [`CameraError::NotMonotone`] for the checks of the LUT.
    pub fn parse_spi1d(text: &str, origin: &str) -> Result<Self, CameraError> {
        let (mut from, mut length, mut components) = (None, None, None);
        let mut version = false;
        let mut rows: Vec<Row> = Vec::new();
        let mut state = 0u8; // 0: header, 1: inside { }, 2: after }
        let mut close_line = 0;
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let content = raw.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            match state {
                0 => {
                    let mut words = content.split_whitespace();
                    let key = words.next().unwrap_or("");
                    let rest = content[key.len()..].trim();
                    match key {
                        "Version" => {
                            if rest != "1" {
                                return Err(parse_error(
                                    origin,
                                    line,
                                    format!("Version {rest}: only Version 1 is known"),
                                ));
                            }
                            version = true;
                        }
                        "From" => {
                            let v = numbers(rest, origin, line)?;
                            if v.len() != 2 {
                                return Err(parse_error(
                                    origin,
                                    line,
                                    format!("From takes 2 values, found {}", v.len()),
                                ));
                            }
                            from = Some(((v[0], v[1]), line));
                        }
                        "Length" => length = Some((parse_size(rest, origin, line)?, line)),
                        "Components" => {
                            let c = match rest {
                                "1" => 1,
                                "3" => 3,
                                _ => {
                                    return Err(parse_error(
                                        origin,
                                        line,
                                        format!("Components {rest}: expected 1 or 3"),
                                    ))
                                }
                            };
                            components = Some(c);
                        }
                        "{" => state = 1,
                        _ => {
                            return Err(parse_error(
                                origin,
                                line,
                                format!("unknown keyword `{key}`"),
                            ))
                        }
                    }
                }
                1 if content == "}" => {
                    state = 2;
                    close_line = line;
                }
                1 => rows.push(Row {
                    line,
                    values: numbers(content, origin, line)?,
                }),
                _ => {
                    return Err(parse_error(
                        origin,
                        line,
                        "text after the closing `}`".into(),
                    ))
                }
            }
        }
        let last = text.lines().count().max(1);
        if !version {
            return Err(parse_error(origin, 1, "no `Version 1` line".into()));
        }
        let Some(((a, b), from_line)) = from else {
            return Err(parse_error(origin, 1, "no `From` line".into()));
        };
        let Some((length, length_line)) = length else {
            return Err(parse_error(origin, 1, "no `Length` line".into()));
        };
        let components = components.unwrap_or(1);
        if state != 2 {
            return Err(parse_error(
                origin,
                last,
                "the entries are not enclosed in `{ … }`".into(),
            ));
        }
        if let Some(r) = rows.iter().find(|r| r.values.len() != components) {
            return Err(parse_error(
                origin,
                r.line,
                format!(
                    "{} values on an entry line, Components says {components}",
                    r.values.len()
                ),
            ));
        }
        if rows.len() != length {
            return Err(parse_error(
                origin,
                close_line.max(length_line),
                format!("{} entries, Length says {length}", rows.len()),
            ));
        }
        Self::build(rows, components, [(a, b); 3], origin, from_line)
    }

    /// Checks the domain (finite, min < max), the entries (finite) and monotony, and stores them.
    fn build(
        rows: Vec<Row>,
        components: usize,
        domain: [(f32, f32); 3],
        origin: &str,
        domain_line: usize,
    ) -> Result<Self, CameraError> {
        for (channel, &(min, max)) in domain.iter().enumerate().take(components.max(1)) {
            if !(min.is_finite() && max.is_finite() && min < max) {
                return Err(CameraError::LutDomain {
                    origin: origin.to_string(),
                    line: domain_line,
                    channel,
                    min,
                    max,
                });
            }
        }
        for r in &rows {
            if let Some(&value) = r.values.iter().find(|v| !v.is_finite()) {
                return Err(CameraError::LutValue {
                    origin: origin.to_string(),
                    line: r.line,
                    value,
                });
            }
        }
        for (k, w) in rows.windows(2).enumerate() {
            for channel in 0..components {
                let (previous, value) = (w[0].values[channel], w[1].values[channel]);
                if value < previous {
                    let index = k + 1;
                    return Err(CameraError::NotMonotone {
                        origin: origin.to_string(),
                        line: w[1].line,
                        previous_line: w[0].line,
                        channel,
                        index,
                        previous,
                        value,
                    });
                }
            }
        }
        Ok(Self {
            values: rows.into_iter().flat_map(|r| r.values).collect(),
            components,
            domain,
            origin: origin.to_string(),
        })
    }

    /// The number of entries per channel.
    #[must_use]
    pub fn size(&self) -> usize {
        self.values.len() / self.components
    }

    /// 1 (one curve applied to every channel) or 3.
    #[must_use]
    pub fn components(&self) -> usize {
        self.components
    }

    /// The input domain `(min, max)` of `channel` (0, 1, 2).
    ///
    /// # Panics
    /// If `channel > 2`.
    #[must_use]
    pub fn domain(&self, channel: usize) -> (f32, f32) {
        self.domain[channel]
    }

    /// Where the LUT came from (the file name given to the parser).
    #[must_use]
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// The entry `index` of `channel`'s curve (a single-curve LUT has the same curve on every
    /// channel).
    ///
    /// # Panics
    /// If `index >= self.size()` or `channel > 2`.
    #[must_use]
    pub fn entry(&self, channel: usize, index: usize) -> f32 {
        assert!(channel < 3, "channel {channel} of 0..3");
        let c = if self.components == 1 { 0 } else { channel };
        self.values[index * self.components + c]
    }

    /// `channel`'s curve at `v`: `v` clamped to the channel's domain, then linear interpolation
    /// between the two nearest entries (exact at the entries, exact for a linear curve up to
    /// rounding). A NaN `v` gives the first entry.
    ///
    /// # Panics
    /// If `channel > 2`.
    #[must_use]
    pub fn apply(&self, channel: usize, v: f32) -> f32 {
        let (min, max) = self.domain[channel];
        let last = self.size() - 1;
        // `max(min)` first: NaN becomes `min`.
        let t = (v.max(min).min(max) - min) / (max - min) * last as f32;
        let i = (t as usize).min(last.saturating_sub(1));
        let f = t - i as f32;
        let a = self.entry(channel, i);
        if last == 0 {
            return a;
        }
        let b = self.entry(channel, i + 1);
        a + f * (b - a)
    }
}

fn parse_error(origin: &str, line: usize, message: String) -> CameraError {
    CameraError::Parse {
        origin: origin.to_string(),
        line,
        message,
    }
}

/// The whitespace-separated numbers of `text`.
fn numbers(text: &str, origin: &str, line: usize) -> Result<Vec<f32>, CameraError> {
    text.split_whitespace()
        .map(|w| {
            w.parse::<f32>()
                .map_err(|_| parse_error(origin, line, format!("`{w}` is not a number")))
        })
        .collect()
}

fn three(text: &str, origin: &str, line: usize) -> Result<[f32; 3], CameraError> {
    let v = numbers(text, origin, line)?;
    <[f32; 3]>::try_from(v.as_slice()).map_err(|_| {
        parse_error(
            origin,
            line,
            format!("{} values, expected 3 (R G B)", v.len()),
        )
    })
}

/// A LUT size in `2..=MAX_LUT_SIZE`.
fn parse_size(text: &str, origin: &str, line: usize) -> Result<usize, CameraError> {
    let size: usize = text
        .parse()
        .map_err(|_| parse_error(origin, line, format!("`{text}` is not a LUT size")))?;
    if !(2..=MAX_LUT_SIZE).contains(&size) {
        return Err(CameraError::LutSize {
            origin: origin.to_string(),
            line,
            size,
            min: 2,
            max: MAX_LUT_SIZE,
        });
    }
    Ok(size)
}
