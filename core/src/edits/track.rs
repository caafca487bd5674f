//! Keyframed edits over time ([`EditTrack`]): one channel per (target, operation) pair,
//! interpolated between its keys.

use super::{Edit, EditSet, LightOp, LightSel};

/// One animated parameter: a target and an operation kind, with keys sorted by time.
#[derive(Clone, Debug, PartialEq)]
struct Channel {
    target: Option<LightSel>,
    kind: &'static str,
    keys: Vec<(f64, Edit)>,
}

/// Keyframed edits: for each (target, operation) pair, values are interpolated linearly between
/// keys and held before the first and after the last. `remove` keys count as `scale = 0`, so a
/// `scale = 1` key followed by a `remove` key is a fade-out. Channels are applied in the order
/// they first appear.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EditTrack {
    channels: Vec<Channel>,
}

impl EditTrack {
    /// Builds the track from `(t, edit)` keys.
    #[must_use]
    pub fn new(keys: Vec<(f64, Edit)>) -> Self {
        let mut channels: Vec<Channel> = Vec::new();
        for (t, e) in keys {
            let e = match e {
                Edit::Light {
                    light,
                    op: LightOp::Remove,
                } => Edit::Light {
                    light,
                    op: LightOp::Scale(0.0),
                },
                other => other,
            };
            let (target, kind) = match &e {
                Edit::ShScale(_) => (None, "sh-scale"),
                Edit::Light { light, op } => (Some(light.clone()), op.kind()),
            };
            match channels
                .iter_mut()
                .find(|c| c.target == target && c.kind == kind)
            {
                Some(c) => c.keys.push((t, e)),
                None => channels.push(Channel {
                    target,
                    kind,
                    keys: vec![(t, e)],
                }),
            }
        }
        for c in &mut channels {
            c.keys.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        Self { channels }
    }

    /// The edits in effect at time `t` (seconds).
    #[must_use]
    pub fn at(&self, t: f64) -> EditSet {
        EditSet::new(self.channels.iter().map(|c| sample(&c.keys, t)).collect())
    }
}

fn sample(keys: &[(f64, Edit)], t: f64) -> Edit {
    let first = &keys[0];
    let last = &keys[keys.len() - 1];
    if t <= first.0 {
        return first.1.clone();
    }
    if t >= last.0 {
        return last.1.clone();
    }
    let k = keys
        .windows(2)
        .find(|w| t >= w[0].0 && t <= w[1].0)
        .expect("t lies between the first and last keys");
    let (t0, t1) = (k[0].0, k[1].0);
    let s = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
    lerp_edit(&k[0].1, &k[1].1, s)
}

fn lerp_edit(a: &Edit, b: &Edit, s: f64) -> Edit {
    let l = |x: f64, y: f64| x + (y - x) * s;
    let l3 = |x: [f64; 3], y: [f64; 3]| [l(x[0], y[0]), l(x[1], y[1]), l(x[2], y[2])];
    match (a, b) {
        (Edit::ShScale(x), Edit::ShScale(y)) => Edit::ShScale(l(*x, *y)),
        (Edit::Light { light, op: oa }, Edit::Light { op: ob, .. }) => {
            let op = match (*oa, *ob) {
                (LightOp::Scale(x), LightOp::Scale(y)) => LightOp::Scale(l(x, y)),
                (LightOp::Tint(x), LightOp::Tint(y)) => LightOp::Tint(l3(x, y)),
                (LightOp::Add(x), LightOp::Add(y)) => LightOp::Add(l3(x, y)),
                (LightOp::Widen(x), LightOp::Widen(y)) => LightOp::Widen(l(x, y)),
                // Exponents interpolate in log space (so the width changes evenly).
                (LightOp::Exponent(x), LightOp::Exponent(y)) => {
                    LightOp::Exponent((l(x.ln(), y.ln())).exp())
                }
                _ => *oa,
            };
            Edit::Light {
                light: light.clone(),
                op,
            }
        }
        _ => a.clone(),
    }
}
