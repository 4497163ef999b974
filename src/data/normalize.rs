//! Per-dimension min–max normalisation of state vectors (the state variant's input scaling, fitted
//! on the training frames and saved with a run).

use crate::data::features::ROBOT_FEATURES;

/// Per-dimension min–max normalisation of state vectors to [−1, 1] (reference §6), from dataset
/// statistics. Dimensions that never vary map to 0.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MinMaxNormalizer {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl MinMaxNormalizer {
    /// Statistics of `rows` (each of the same length); `None` if there are none.
    pub fn fit<'a>(rows: impl IntoIterator<Item = &'a [f32]>) -> Option<MinMaxNormalizer> {
        let mut it = rows.into_iter();
        let first = it.next()?;
        let (mut min, mut max) = (first.to_vec(), first.to_vec());
        for r in it {
            assert_eq!(r.len(), min.len(), "state rows of different lengths");
            for (i, &v) in r.iter().enumerate() {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        Some(MinMaxNormalizer { min, max })
    }

    /// 2 (x − min) / (max − min) − 1 per dimension (0 where the range is below 1e−9).
    pub fn apply(&self, x: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; x.len()];
        self.apply_into(x, &mut out);
        out
    }

    /// The normalised robot part of a state feature vector (its first ROBOT_FEATURES entries,
    /// scaled with their own statistics) into `out` (ROBOT_FEATURES long).
    pub fn robot_obs_into(&self, state: &[f32], out: &mut [f32]) {
        self.apply_into(&state[..ROBOT_FEATURES], &mut out[..ROBOT_FEATURES]);
    }

    /// [`apply`](Self::apply) into a caller's buffer (no allocation).
    pub fn apply_into(&self, x: &[f32], out: &mut [f32]) {
        for (o, (&v, (&lo, &hi))) in out.iter_mut().zip(x.iter().zip(self.min.iter().zip(&self.max))) {
            let span = hi - lo;
            *o = if span > 1e-9 { 2.0 * (v - lo) / span - 1.0 } else { 0.0 };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_max_maps_the_data_range_to_plus_minus_one() {
        let rows = [vec![0.0f32, 5.0, 1.0], vec![2.0, -5.0, 1.0], vec![1.0, 0.0, 1.0]];
        let n = MinMaxNormalizer::fit(rows.iter().map(|r| r.as_slice())).unwrap();
        assert_eq!(n.apply(&rows[0]), vec![-1.0, 1.0, 0.0]);
        assert_eq!(n.apply(&rows[1]), vec![1.0, -1.0, 0.0]);
        assert_eq!(n.apply(&rows[2]), vec![0.0, 0.0, 0.0]);
        assert!(MinMaxNormalizer::fit(std::iter::empty()).is_none());
    }
}
