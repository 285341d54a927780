/// A box in R^n with per-dimension bounds (Gymnasium's `Box`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BoxSpace {
    pub low: Vec<f32>,
    pub high: Vec<f32>,
}

impl BoxSpace {
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Self {
        assert_eq!(low.len(), high.len(), "bounds of different lengths");
        assert!(
            low.iter().zip(&high).all(|(l, h)| l <= h),
            "low bound above high bound"
        );
        Self { low, high }
    }

    /// The same bounds `[-b, b]` in every one of `dim` dimensions.
    pub fn symmetric(dim: usize, bound: f32) -> Self {
        Self::new(vec![-bound; dim], vec![bound; dim])
    }

    pub fn dim(&self) -> usize {
        self.low.len()
    }

    pub fn contains(&self, x: &[f32]) -> bool {
        x.len() == self.dim()
            && x.iter()
                .zip(self.low.iter().zip(&self.high))
                .all(|(v, (l, h))| (l..=h).contains(&v))
    }

    /// Clips `x` into the box, in place.
    pub fn clip(&self, x: &mut [f32]) {
        for (v, (l, h)) in x.iter_mut().zip(self.low.iter().zip(&self.high)) {
            *v = v.clamp(*l, *h);
        }
    }

    /// A uniform draw (only meaningful for bounded boxes such as action spaces).
    pub fn sample(&self, rng: &mut impl rand::Rng, out: &mut [f32]) {
        for (v, (l, h)) in out.iter_mut().zip(self.low.iter().zip(&self.high)) {
            *v = rng.random_range(*l..=*h);
        }
    }
}
