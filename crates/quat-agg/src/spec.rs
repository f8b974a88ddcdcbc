//! `AggSpec`: the aggregation methods by the names used in reports, and their checked parameters.

use std::fmt;
use std::str::FromStr;

use crate::error::{AggError, Result};
use crate::sample::Weighting;

/// The fraction of the least confident samples that `pruned` drops, in [0, 1).
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd)]
pub struct DropFraction(f32);

impl DropFraction {
    /// A checked fraction; `λ = 0.75` drops 75 % of the samples (paper, Table 2).
    pub fn new(value: f32) -> Result<Self> {
        if (0.0..1.0).contains(&value) {
            Ok(Self(value))
        } else {
            Err(AggError::InvalidDropFraction { value })
        }
    }

    /// The fraction λ.
    pub fn get(self) -> f32 {
        self.0
    }
}

/// The RANSAC inlier threshold on the angular distance, in radians, in (0, π].
///
/// π is the largest angle between two rotations, so a larger threshold would change nothing.
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd)]
pub struct InlierThreshold(f32);

impl InlierThreshold {
    /// A checked threshold; the paper uses 0.1 to 0.4 rad (Table 3).
    pub fn from_rad(value_rad: f32) -> Result<Self> {
        if value_rad > 0.0 && value_rad <= std::f32::consts::PI {
            Ok(Self(value_rad))
        } else {
            Err(AggError::InvalidInlierThreshold { value_rad })
        }
    }

    /// The threshold in radians.
    pub fn rad(self) -> f32 {
        self.0
    }

    /// The bound on |q·q̂| for unit quaternions: 2·acos(|q·q̂|) < t exactly when |q·q̂| > cos(t/2).
    ///
    /// It is clamped at 0 so that t = π, where cos(t/2) rounds to a tiny negative number, never
    /// accepts an exactly orthogonal quaternion (at distance π) or a zeroed unusable sample.
    pub(crate) fn abs_dot_bound(self) -> f32 {
        (0.5 * self.0).cos().max(0.0)
    }
}

/// One aggregation method with its parameters, named as in the paper's tables.
///
/// `Display` and `FromStr` use the names `naive`, `markley`, `markley-norm`, `markley-segm`,
/// `pruned(0.75)`, `single`, `ransac(0.2)` and `wransac(0.2)`, and round-trip exactly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AggSpec {
    /// The normalised sum, each sample aligned to the hemisphere of the most confident one.
    Naive,
    /// Markley et al.'s weighted average with the given weights (Table 1).
    Markley(Weighting),
    /// Drop the fraction λ with the lowest norm weights, Markley-average the rest with norm weights (Table 2).
    Pruned(DropFraction),
    /// The sample with the largest norm weight (Table 2, "single").
    Single,
    /// RANSAC with uniform hypotheses and inlier counts, 50 iterations (Table 3).
    Ransac(InlierThreshold),
    /// Weighted RANSAC with norm weights, 50 iterations (Table 3).
    WeightedRansac(InlierThreshold),
}

impl AggSpec {
    /// Every method the paper evaluates, in the order of Tables 1, 2, 3 and 7, each once.
    ///
    /// This is the naive average, Markley with unit, norm and segm. weights, pruned(0.5, 0.75, 0.85,
    /// 0.9, 0.95), single, RANSAC(0.1 … 0.4) and W-RANSAC(0.1 … 0.4).
    pub fn paper_set() -> Vec<AggSpec> {
        let mut specs = vec![
            AggSpec::Naive,
            AggSpec::Markley(Weighting::Unit),
            AggSpec::Markley(Weighting::Norm),
            AggSpec::Markley(Weighting::Segmentation),
        ];
        for lambda in [0.5, 0.75, 0.85, 0.9, 0.95] {
            specs.extend(DropFraction::new(lambda).ok().map(AggSpec::Pruned));
        }
        specs.push(AggSpec::Single);
        for t in [0.1, 0.2, 0.3, 0.4] {
            specs.extend(InlierThreshold::from_rad(t).ok().map(AggSpec::Ransac));
        }
        for t in [0.1, 0.2, 0.3, 0.4] {
            specs.extend(
                InlierThreshold::from_rad(t)
                    .ok()
                    .map(AggSpec::WeightedRansac),
            );
        }
        specs
    }

    /// Parses `all` ([`AggSpec::paper_set`]) or a comma-separated list of specs such as
    /// `markley-norm,pruned(0.75),wransac(0.2)`; commas inside parentheses do not split.
    pub fn parse_list(list: &str) -> Result<Vec<AggSpec>> {
        if list.trim() == "all" {
            return Ok(AggSpec::paper_set());
        }
        let specs = split_outside_parentheses(list)
            .into_iter()
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(str::parse)
            .collect::<Result<Vec<AggSpec>>>()?;
        if specs.is_empty() {
            return Err(AggError::EmptyList {
                list: list.to_owned(),
            });
        }
        Ok(specs)
    }
}

/// Splits `list` at the commas outside parentheses.
fn split_outside_parentheses(list: &str) -> Vec<&str> {
    let mut parts = Vec::new();
    let mut depth = 0i32;
    let mut start = 0;
    for (i, c) in list.char_indices() {
        match c {
            '(' => depth += 1,
            ')' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(&list[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&list[start..]);
    parts
}

impl fmt::Display for AggSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AggSpec::Naive => f.write_str("naive"),
            AggSpec::Markley(Weighting::Unit) => f.write_str("markley"),
            AggSpec::Markley(Weighting::Norm) => f.write_str("markley-norm"),
            AggSpec::Markley(Weighting::Segmentation) => f.write_str("markley-segm"),
            AggSpec::Pruned(lambda) => write!(f, "pruned({})", lambda.get()),
            AggSpec::Single => f.write_str("single"),
            AggSpec::Ransac(t) => write!(f, "ransac({})", t.rad()),
            AggSpec::WeightedRansac(t) => write!(f, "wransac({})", t.rad()),
        }
    }
}

impl FromStr for AggSpec {
    type Err = AggError;

    fn from_str(text: &str) -> Result<Self> {
        let invalid = |reason: String| AggError::InvalidSpec {
            spec: text.to_owned(),
            reason,
        };
        let name = text.trim();
        match name {
            "naive" => return Ok(AggSpec::Naive),
            "markley" => return Ok(AggSpec::Markley(Weighting::Unit)),
            "markley-norm" => return Ok(AggSpec::Markley(Weighting::Norm)),
            "markley-segm" => return Ok(AggSpec::Markley(Weighting::Segmentation)),
            "single" => return Ok(AggSpec::Single),
            _ => {}
        }
        let Some((method, rest)) = name.split_once('(') else {
            return Err(invalid("unknown name".to_owned()));
        };
        let Some(argument) = rest.strip_suffix(')') else {
            return Err(invalid("missing closing parenthesis".to_owned()));
        };
        let value: f32 = argument
            .trim()
            .parse()
            .map_err(|_| invalid(format!("`{argument}` is not a number")))?;
        let checked = match method.trim() {
            "pruned" => DropFraction::new(value).map(AggSpec::Pruned),
            "ransac" => InlierThreshold::from_rad(value).map(AggSpec::Ransac),
            "wransac" => InlierThreshold::from_rad(value).map(AggSpec::WeightedRansac),
            other => return Err(invalid(format!("unknown method `{other}`"))),
        };
        checked.map_err(|e| invalid(e.to_string()))
    }
}
