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
    let err = SpecErr { spec };
    let tokens: Vec<&str> = spec.split(':').map(str::trim).collect();
    let first = tokens[0];
    if first == "sh" {
        return parse_sh(&tokens, &err);
    }
    let (light, rest) = parse_selector(&tokens, &err)?;
    let op_tok = rest
        .first()
        .copied()
        .ok_or_else(|| err.at(first, format!("missing operation; allowed: {OPS}")))?;
    if let Some(extra) = rest.get(1) {
        return Err(err.at(
            extra,
            "one operation per spec (use several --edit flags)".into(),
        ));
    }
    let op = parse_op(op_tok, &err)?;
    op.validate().map_err(|e| err.at(op_tok, e.to_string()))?;
    Ok(Edit::Light { light, op })
}

/// Builds [`EditError::Spec`] for one spec string.
struct SpecErr<'a> {
    spec: &'a str,
}

impl SpecErr<'_> {
    fn at(&self, token: &str, message: String) -> EditError {
        EditError::Spec {
            spec: self.spec.to_string(),
            token: token.to_string(),
            message,
        }
    }
}

/// `sh:scale=S` (`tokens[0]` is `sh`).
fn parse_sh(tokens: &[&str], err: &SpecErr<'_>) -> Result<Edit, EditError> {
    let first = tokens[0];
    let op = tokens
        .get(1)
        .copied()
        .ok_or_else(|| err.at(first, "`sh` needs `:scale=S`".into()))?;
    if tokens.len() > 2 {
        return Err(err.at(tokens[2], "unexpected token after the SH edit".into()));
    }
    let v = op
        .strip_prefix("scale=")
        .ok_or_else(|| err.at(op, "the SH weight allows only `scale=S`".into()))?;
    let s = parse_num(v).map_err(|m| err.at(op, m))?;
    LightOp::Scale(s)
        .validate()
        .map_err(|_| err.at(op, "sh:scale needs a finite number >= 0".into()))?;
    Ok(Edit::ShScale(s))
}

/// `light=SELECTOR` (with the `:x,y,z` token of a `dir` selector): the selector and the tokens
/// after it.
fn parse_selector<'t>(
    tokens: &'t [&'t str],
    err: &SpecErr<'_>,
) -> Result<(LightSel, &'t [&'t str]), EditError> {
    let first = tokens[0];
    let sel = match first.split_once('=') {
        Some((k, v)) if k.trim() == "light" => v.trim(),
        _ => return Err(err.at(first, "an edit starts with `light=SELECTOR` or `sh`".into())),
    };
    if sel == "dir" {
        let v = tokens
            .get(1)
            .copied()
            .ok_or_else(|| err.at(first, "`light=dir` needs `:x,y,z`".into()))?;
        let d = parse_vec3(v).map_err(|m| err.at(v, m))?;
        if DVec3::from_array(d).length() < 1e-12 {
            return Err(err.at(v, "the direction must be non-zero".into()));
        }
        Ok((LightSel::Nearest(DVec3::from_array(d)), &tokens[2..]))
    } else if sel.is_empty() {
        Err(err.at(
            first,
            "empty light selector: give an index, a name (e.g. L3) or `dir:x,y,z`".into(),
        ))
    } else if sel.bytes().all(|b| b.is_ascii_digit()) {
        let i = sel
            .parse()
            .map_err(|_| err.at(sel, "light index too large".into()))?;
        Ok((LightSel::Index(i), &tokens[1..]))
    } else {
        Ok((LightSel::Name(sel.to_string()), &tokens[1..]))
    }
}

/// One operation token, `NAME` or `NAME=VALUE` (not yet range-checked).
fn parse_op(op_tok: &str, err: &SpecErr<'_>) -> Result<LightOp, EditError> {
    let (name, val) = match op_tok.split_once('=') {
        Some((n, v)) => (n.trim(), Some(v.trim())),
        None => (op_tok, None),
    };
    let need = || val.ok_or_else(|| err.at(op_tok, format!("`{name}` needs a value")));
    let op = match name {
        "scale" => LightOp::Scale(parse_num(need()?).map_err(|m| err.at(op_tok, m))?),
        "tint" => LightOp::Tint(parse_vec3(need()?).map_err(|m| err.at(op_tok, m))?),
        "add" => LightOp::Add(parse_vec3(need()?).map_err(|m| err.at(op_tok, m))?),
        "widen" => LightOp::Widen(parse_num(need()?).map_err(|m| err.at(op_tok, m))?),
        "exponent" => LightOp::Exponent(parse_num(need()?).map_err(|m| err.at(op_tok, m))?),
        "remove" => {
            if val.is_some() {
                return Err(err.at(op_tok, "`remove` takes no value".into()));
            }
            LightOp::Remove
        }
        _ => return Err(err.at(op_tok, format!("unknown operation; allowed: {OPS}"))),
    };
    Ok(op)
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
