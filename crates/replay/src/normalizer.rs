//! Running mean and standard deviation of observations and goals, as the
//! reference implementation keeps them: values clipped to ±`clip_obs`
//! before they are counted, `std = max(sqrt(var), eps)`.

#[derive(Debug, Clone)]
pub struct RunningStats {
    sum: Vec<f64>,
    sumsq: Vec<f64>,
    count: f64,
}

impl RunningStats {
    pub fn new(dim: usize) -> Self {
        RunningStats {
            sum: vec![0.0; dim],
            sumsq: vec![0.0; dim],
            count: 0.0,
        }
    }

    pub fn add(&mut self, x: &[f32], clip: f32) {
        for (i, &v) in x.iter().enumerate() {
            let v = v.clamp(-clip, clip) as f64;
            self.sum[i] += v;
            self.sumsq[i] += v * v;
        }
        self.count += 1.0;
    }

    pub fn sum(&self) -> &[f64] {
        &self.sum
    }

    pub fn sumsq(&self) -> &[f64] {
        &self.sumsq
    }

    pub fn count(&self) -> f64 {
        self.count
    }

    /// Puts back sums a snapshot kept; false (and nothing changed) when
    /// they are of another dimension.
    pub fn set(&mut self, sum: &[f64], sumsq: &[f64], count: f64) -> bool {
        if sum.len() != self.sum.len() || sumsq.len() != self.sum.len() {
            return false;
        }
        self.sum.copy_from_slice(sum);
        self.sumsq.copy_from_slice(sumsq);
        self.count = count;
        true
    }

    /// Writes means then standard deviations.
    pub fn write(&self, mean: &mut [f32], std: &mut [f32], eps: f64) {
        let n = self.count.max(1.0);
        for i in 0..self.sum.len() {
            let m = self.sum[i] / n;
            let var = (self.sumsq[i] / n - m * m).max(0.0);
            mean[i] = m as f32;
            std[i] = var.sqrt().max(eps) as f32;
        }
    }
}

#[derive(Debug, Clone)]
pub struct Normalizer {
    pub obs: RunningStats,
    pub goal: RunningStats,
    pub clip_obs: f32,
    pub eps: f64,
}

impl Normalizer {
    /// `clip_obs`: values are clipped to ±clip_obs before they are counted;
    /// `eps`: the floor of every standard deviation.
    /// A fresh normaliser of a run's dims and settings.
    pub fn of(cfg: &protocol::RunConfig) -> Self {
        let d = cfg.shape().dims;
        Self::new(d.obs, d.goal, cfg.replay.norm_clip_obs, cfg.replay.norm_eps)
    }

    pub fn new(obs_dim: usize, goal_dim: usize, clip_obs: f32, eps: f64) -> Self {
        Normalizer {
            obs: RunningStats::new(obs_dim),
            goal: RunningStats::new(goal_dim),
            clip_obs,
            eps,
        }
    }

    pub fn add(&mut self, obs: &[f32], goal: &[f32]) {
        self.obs.add(obs, self.clip_obs);
        self.goal.add(goal, self.clip_obs);
    }

    /// `obs_mean | obs_std | goal_mean | goal_std`, the layout snapshots carry.
    pub fn write(&self, out: &mut [f32]) {
        let o = self.obs.sum.len();
        let (om, rest) = out.split_at_mut(o);
        let (os, rest) = rest.split_at_mut(o);
        let g = self.goal.sum.len();
        let (gm, gs) = rest.split_at_mut(g);
        self.obs.write(om, os, self.eps);
        self.goal.write(gm, gs, self.eps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_clip_and_floor() {
        let mut n = Normalizer::new(2, 1, 200.0, 0.01);
        n.add(&[1.0, 5.0], &[1000.0]);
        n.add(&[3.0, 5.0], &[1000.0]);
        let mut out = [0.0; 6];
        n.write(&mut out);
        assert_eq!(&out[..4], &[2.0, 5.0, 1.0, 0.01]);
        // Clipped to 200 before counting; constant, so the std floor applies.
        assert_eq!(&out[4..], &[200.0, 0.01]);
    }
}
