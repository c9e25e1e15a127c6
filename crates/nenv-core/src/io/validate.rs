//! Validation of pixel values: NaN, infinite and negative values.
//!
//! Radiance is finite and non-negative. A map that breaks this would poison every sampler (a NaN
//! weight makes a CDF meaningless) so, by default, loading such a map is an error that says how
//! many values of each kind there are and where the first one is. With
//! [`InvalidPolicy::ReplaceWithZero`] they are set to 0 and the report's warnings say what changed.
//!
//! A map that is valid but black (all weights zero) is not an error: the samplers fall back to
//! uniform sphere sampling.

/// What to do with NaN, infinite and negative pixel values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum InvalidPolicy {
    /// Refuse the map (the default).
    #[default]
    Error,
    /// Replace each bad value by 0 and warn.
    ReplaceWithZero,
}

/// The first bad value found, scanning rows top to bottom, columns left to right, then R, G, B.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BadValue {
    /// Row of the pixel (0 at the top).
    pub row: usize,
    /// Column of the pixel.
    pub col: usize,
    /// 0, 1, 2 for R, G, B.
    pub channel: usize,
    /// The value found.
    pub value: f32,
}

/// Counts of bad values (per channel value, not per pixel) in a map.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ValidationReport {
    /// NaN channel values.
    pub nan: usize,
    /// `+inf` channel values.
    pub pos_inf: usize,
    /// `-inf` channel values.
    pub neg_inf: usize,
    /// Finite values below zero (`-0.0` is fine).
    pub negative: usize,
    /// The first bad value in row-major order, if any.
    pub first: Option<BadValue>,
    /// Whether the bad values were replaced by 0.
    pub replaced: bool,
}

const CHANNELS: [&str; 3] = ["R", "G", "B"];

impl ValidationReport {
    /// Scans the pixels of a `width`-wide map.
    pub fn scan(pixels: &[[f32; 3]], width: usize) -> Self {
        let mut rep = ValidationReport::default();
        for (i, p) in pixels.iter().enumerate() {
            for (ch, &x) in p.iter().enumerate() {
                let bad = if x.is_nan() {
                    rep.nan += 1;
                    true
                } else if x == f32::INFINITY {
                    rep.pos_inf += 1;
                    true
                } else if x == f32::NEG_INFINITY {
                    rep.neg_inf += 1;
                    true
                } else if x < 0.0 {
                    rep.negative += 1;
                    true
                } else {
                    false
                };
                if bad && rep.first.is_none() {
                    rep.first = Some(BadValue {
                        row: i / width.max(1),
                        col: i % width.max(1),
                        channel: ch,
                        value: x,
                    });
                }
            }
        }
        rep
    }

    /// Total number of bad values.
    pub fn total(&self) -> usize {
        self.nan + self.pos_inf + self.neg_inf + self.negative
    }

    /// True when no value was NaN, infinite or negative.
    pub fn is_clean(&self) -> bool {
        self.total() == 0
    }

    /// One line: the counts of each kind and the first bad value, e.g.
    /// `2 NaN, 0 +Inf, 0 -Inf, 1 negative values; first at row 3, col 7, channel G: NaN`.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "{} NaN, {} +Inf, {} -Inf, {} negative values",
            self.nan, self.pos_inf, self.neg_inf, self.negative
        );
        if let Some(b) = self.first {
            s += &format!(
                "; first at row {}, col {}, channel {}: {}",
                b.row, b.col, CHANNELS[b.channel], b.value
            );
        }
        s
    }

    /// Warning lines for the user (empty for a clean map).
    pub fn warnings(&self) -> Vec<String> {
        if self.is_clean() {
            return Vec::new();
        }
        let what = if self.replaced {
            "replaced with 0"
        } else {
            "left in place"
        };
        vec![format!("invalid pixel values {what}: {}", self.summary())]
    }
}

/// Sets every NaN, infinite or negative value to 0 (`-0.0` becomes `+0.0` too).
pub(crate) fn replace_invalid(pixels: &mut [[f32; 3]]) {
    for p in pixels {
        for x in p.iter_mut() {
            if !(x.is_finite() && *x >= 0.0) || *x == 0.0 {
                *x = 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_each_kind_and_finds_the_first() {
        let px = vec![
            [0.0, -0.0, 1.0],
            [2.0, f32::NAN, -1.0],
            [f32::INFINITY, f32::NEG_INFINITY, f32::NAN],
        ];
        let rep = ValidationReport::scan(&px, 2);
        assert_eq!(
            (rep.nan, rep.pos_inf, rep.neg_inf, rep.negative),
            (2, 1, 1, 1)
        );
        let first = rep.first.unwrap();
        assert_eq!((first.row, first.col, first.channel), (0, 1, 1));
        assert!(first.value.is_nan());
        let s = rep.summary();
        assert!(s.contains("2 NaN, 1 +Inf, 1 -Inf, 1 negative"), "{s}");
        assert!(s.contains("row 0, col 1, channel G: NaN"), "{s}");
        assert_eq!(rep.warnings().len(), 1);
        let mut px = px;
        replace_invalid(&mut px);
        assert!(ValidationReport::scan(&px, 2).is_clean());
        assert_eq!(px[1], [2.0, 0.0, 0.0]);
        assert!(ValidationReport::scan(&[[0.0; 3]; 4], 2)
            .warnings()
            .is_empty());
    }
}
