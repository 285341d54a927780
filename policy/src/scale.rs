use serde::{Deserialize, Serialize};

/// Affine map between the squashed action `y` in [-1, 1]^n and the env's action box:
/// `a = bias + scale * y`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionScale {
    pub low: Vec<f32>,
    pub high: Vec<f32>,
}

impl ActionScale {
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Self {
        assert_eq!(low.len(), high.len());
        assert!(
            low.iter()
                .zip(&high)
                .all(|(l, h)| l.is_finite() && h.is_finite() && l < h),
            "action bounds must be finite with low < high"
        );
        Self { low, high }
    }

    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// Maps squashed actions in [-1, 1] to env actions, in place.
    pub fn to_env(&self, y: &mut [f32]) {
        for (i, v) in y.iter_mut().enumerate() {
            let (l, h) = (self.low[i % self.dim()], self.high[i % self.dim()]);
            *v = l + (v.clamp(-1.0, 1.0) + 1.0) * 0.5 * (h - l);
        }
    }

    /// Maps env actions to squashed actions in [-1, 1], in place (the inverse of `to_env`).
    pub fn to_unit(&self, a: &mut [f32]) {
        for (i, v) in a.iter_mut().enumerate() {
            let (l, h) = (self.low[i % self.dim()], self.high[i % self.dim()]);
            *v = (2.0 * (*v - l) / (h - l) - 1.0).clamp(-1.0, 1.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_unit_box_to_bounds_and_back() {
        let s = ActionScale::new(vec![-2.0, 0.0], vec![2.0, 1.0]);
        let mut y = [-1.0, 1.0, 0.0, 0.0, 0.5, -0.5];
        s.to_env(&mut y);
        assert_eq!(y, [-2.0, 1.0, 0.0, 0.5, 1.0, 0.25]);
        s.to_unit(&mut y);
        assert_eq!(y, [-1.0, 1.0, 0.0, 0.0, 0.5, -0.5]);
    }
}
