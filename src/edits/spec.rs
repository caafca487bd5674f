//! The edit spec grammar of `relume relight … --edit SPEC` ([`parse_edit_spec`]).

use super::{Edit, EditError, LightOp, LightSel};
use glam::DVec3;

pub(super) const OPS: &str =
    "scale=A, tint=R,G,B, remove, add=R,G,B, widen=W (0..1), exponent=G (>= 1)";

/// Parses one edit spec (`relume relight … --edit SPEC`).
///
/// Grammar (whitespace around tokens is ignored):
///
/// ```text
/// spec     := "sh:scale=" NUM
///           | "light=" selector ":" op
/// selector := INDEX                 (digits: light index)
///           | "dir:" NUM "," NUM "," NUM   (the light nearest to this direction)
///           | NAME                  (a light's name, e.g. L3)
/// op       := "scale=" NUM | "tint=" RGB | "remove" | "add=" RGB
///           | "widen=" NUM (in [0,1]) | "exponent=" NUM (>= 1)
/// RGB      := NUM "," NUM "," NUM
/// ```
///
/// # Errors
/// [`EditError::Spec`] naming the bad token and the allowed values, or [`EditError::InvalidValue`].
pub fn parse_edit_spec(spec: &str) -> Result<Edit, EditError> {
    let err = |token: &str, message: String| EditError::Spec {
        spec: spec.to_string(),
        token: token.to_string(),
        message,
    };
    let tokens: Vec<&str> = spec.split(':').map(str::trim).collect();
    let first = tokens[0];
    if first == "sh" {
        let op = tokens
            .get(1)
            .copied()
            .ok_or_else(|| err(first, "`sh` needs `:scale=S`".into()))?;
        if tokens.len() > 2 {
            return Err(err(tokens[2], "unexpected token after the SH edit".into()));
        }
        let v = op
            .strip_prefix("scale=")
            .ok_or_else(|| err(op, "the SH weight allows only `scale=S`".into()))?;
        let s = parse_num(v).map_err(|m| err(op, m))?;
        LightOp::Scale(s)
            .validate()
            .map_err(|_| err(op, "sh:scale needs a finite number >= 0".into()))?;
        return Ok(Edit::ShScale(s));
    }
    let sel = match first.split_once('=') {
        Some((k, v)) if k.trim() == "light" => v.trim(),
        _ => {
            return Err(err(
                first,
                "an edit starts with `light=SELECTOR` or `sh`".into(),
            ))
        }
    };
    let (light, rest) = if sel == "dir" {
        let v = tokens
            .get(1)
            .copied()
            .ok_or_else(|| err(first, "`light=dir` needs `:x,y,z`".into()))?;
        let d = parse_vec3(v).map_err(|m| err(v, m))?;
        if DVec3::from_array(d).length() < 1e-12 {
            return Err(err(v, "the direction must be non-zero".into()));
        }
        (LightSel::Nearest(DVec3::from_array(d)), &tokens[2..])
    } else if sel.is_empty() {
        return Err(err(
            first,
            "empty light selector: give an index, a name (e.g. L3) or `dir:x,y,z`".into(),
        ));
    } else if sel.bytes().all(|b| b.is_ascii_digit()) {
        (
            LightSel::Index(
                sel.parse()
                    .map_err(|_| err(sel, "light index too large".into()))?,
            ),
            &tokens[1..],
        )
    } else {
        (LightSel::Name(sel.to_string()), &tokens[1..])
    };
    let op_tok = rest
        .first()
        .copied()
        .ok_or_else(|| err(first, format!("missing operation; allowed: {OPS}")))?;
    if let Some(extra) = rest.get(1) {
        return Err(err(
            extra,
            "one operation per spec (use several --edit flags)".into(),
        ));
    }
    let (name, val) = match op_tok.split_once('=') {
        Some((n, v)) => (n.trim(), Some(v.trim())),
        None => (op_tok, None),
    };
    let need = || val.ok_or_else(|| err(op_tok, format!("`{name}` needs a value")));
    let op = match name {
        "scale" => LightOp::Scale(parse_num(need()?).map_err(|m| err(op_tok, m))?),
        "tint" => LightOp::Tint(parse_vec3(need()?).map_err(|m| err(op_tok, m))?),
        "add" => LightOp::Add(parse_vec3(need()?).map_err(|m| err(op_tok, m))?),
        "widen" => LightOp::Widen(parse_num(need()?).map_err(|m| err(op_tok, m))?),
        "exponent" => LightOp::Exponent(parse_num(need()?).map_err(|m| err(op_tok, m))?),
        "remove" => {
            if val.is_some() {
                return Err(err(op_tok, "`remove` takes no value".into()));
            }
            LightOp::Remove
        }
        _ => return Err(err(op_tok, format!("unknown operation; allowed: {OPS}"))),
    };
    op.validate().map_err(|e| err(op_tok, e.to_string()))?;
    Ok(Edit::Light { light, op })
}

fn parse_num(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("`{s}` is not a finite number"))
}

fn parse_vec3(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<&str> = s.split(',').collect();
    if v.len() != 3 {
        return Err(format!("`{s}` must be three comma-separated numbers"));
    }
    Ok([parse_num(v[0])?, parse_num(v[1])?, parse_num(v[2])?])
}
