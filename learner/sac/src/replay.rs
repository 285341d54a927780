//! A preallocated ring replay buffer. Rows live in flat `f32` arrays; sampling gathers a
//! minibatch into reusable staging arrays, then copies them into tensors once.

use rand::Rng;
use tch::{Device, Tensor};

/// One environment step as the learner stores it. Actions are squashed, in [-1, 1].
#[derive(Clone, Copy, Debug)]
pub struct Transition<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: f32,
    pub next_obs: &'a [f32],
    /// True only for a terminal state: a time-limit truncation bootstraps.
    pub terminated: bool,
}

/// A sampled minibatch.
pub struct Batch {
    pub obs: Tensor,
    pub action: Tensor,
    pub reward: Tensor,
    pub next_obs: Tensor,
    /// 1.0 where the next state is terminal.
    pub terminated: Tensor,
}

impl Batch {
    /// New handles to the same tensors (for another thread: a `Tensor` is `Send`, not `Sync`).
    pub fn shallow_clone(&self) -> Batch {
        Batch {
            obs: self.obs.shallow_clone(),
            action: self.action.shallow_clone(),
            reward: self.reward.shallow_clone(),
            next_obs: self.next_obs.shallow_clone(),
            terminated: self.terminated.shallow_clone(),
        }
    }
}

pub struct ReplayBuffer {
    pub obs_dim: usize,
    pub act_dim: usize,
    capacity: usize,
    /// Rows written so far, capped at `capacity`.
    len: usize,
    /// Where the next row goes.
    next: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    staging: Staging,
}

#[derive(Default)]
struct Staging {
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Self {
        assert!(capacity > 0, "replay capacity must be positive");
        Self {
            obs_dim,
            act_dim,
            capacity,
            len: 0,
            next: 0,
            obs: vec![0.0; capacity * obs_dim],
            action: vec![0.0; capacity * act_dim],
            reward: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            terminated: vec![0.0; capacity],
            staging: Staging::default(),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Appends a transition, overwriting the oldest once full.
    pub fn push(&mut self, t: &Transition) {
        assert_eq!(t.obs.len(), self.obs_dim, "observation width");
        assert_eq!(t.next_obs.len(), self.obs_dim, "next observation width");
        assert_eq!(t.action.len(), self.act_dim, "action width");
        let i = self.next;
        let (o, a) = (self.obs_dim, self.act_dim);
        self.obs[i * o..(i + 1) * o].copy_from_slice(t.obs);
        self.next_obs[i * o..(i + 1) * o].copy_from_slice(t.next_obs);
        self.action[i * a..(i + 1) * a].copy_from_slice(t.action);
        self.reward[i] = t.reward;
        self.terminated[i] = f32::from(u8::from(t.terminated));
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Drops every transition (the Self-Transfer `clear` option).
    pub fn clear(&mut self) {
        self.len = 0;
        self.next = 0;
    }

    /// Row `i` (0 = oldest still held).
    pub fn get(&self, i: usize) -> Transition<'_> {
        assert!(i < self.len);
        let row = (self.next + self.capacity - self.len + i) % self.capacity;
        let (o, a) = (self.obs_dim, self.act_dim);
        Transition {
            obs: &self.obs[row * o..(row + 1) * o],
            action: &self.action[row * a..(row + 1) * a],
            reward: self.reward[row],
            next_obs: &self.next_obs[row * o..(row + 1) * o],
            terminated: self.terminated[row] != 0.0,
        }
    }

    /// Samples `n` rows uniformly with replacement.
    pub fn sample(&mut self, n: usize, rng: &mut impl Rng, device: Device) -> Batch {
        assert!(self.len > 0, "sampling an empty replay buffer");
        let (o, a) = (self.obs_dim, self.act_dim);
        let s = &mut self.staging;
        for v in [
            &mut s.obs,
            &mut s.action,
            &mut s.reward,
            &mut s.next_obs,
            &mut s.terminated,
        ] {
            v.clear();
        }
        for _ in 0..n {
            let row = rng.random_range(0..self.len);
            s.obs.extend_from_slice(&self.obs[row * o..(row + 1) * o]);
            s.next_obs
                .extend_from_slice(&self.next_obs[row * o..(row + 1) * o]);
            s.action
                .extend_from_slice(&self.action[row * a..(row + 1) * a]);
            s.reward.push(self.reward[row]);
            s.terminated.push(self.terminated[row]);
        }
        let n = n as i64;
        let tensor =
            |v: &[f32], w: usize| Tensor::from_slice(v).view([n, w as i64]).to_device(device);
        Batch {
            obs: tensor(&s.obs, o),
            action: tensor(&s.action, a),
            reward: Tensor::from_slice(&s.reward).to_device(device),
            next_obs: tensor(&s.next_obs, o),
            terminated: Tensor::from_slice(&s.terminated).to_device(device),
        }
    }

    /// Raw contents for checkpoints: header numbers and the held rows, oldest first.
    pub fn to_bytes(&self) -> (serde_json::Value, Vec<u8>) {
        let meta = serde_json::json!({
            "capacity": self.capacity, "len": self.len,
            "obs_dim": self.obs_dim, "act_dim": self.act_dim,
        });
        let row_floats = 2 * self.obs_dim + self.act_dim + 2;
        let mut bytes = Vec::with_capacity(self.len * row_floats * 4);
        for i in 0..self.len {
            let t = self.get(i);
            let terminated = f32::from(u8::from(t.terminated));
            for v in t
                .obs
                .iter()
                .chain(t.action)
                .chain([&t.reward])
                .chain(t.next_obs)
                .chain([&terminated])
            {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        (meta, bytes)
    }

    /// Rebuilds a buffer from [`ReplayBuffer::to_bytes`].
    pub fn from_bytes(meta: &serde_json::Value, bytes: &[u8]) -> Result<Self, String> {
        let field = |k: &str| {
            meta.get(k)
                .and_then(serde_json::Value::as_u64)
                .map(|v| v as usize)
                .ok_or_else(|| format!("replay metadata lacks {k}"))
        };
        let (capacity, len, o, a) = (
            field("capacity")?,
            field("len")?,
            field("obs_dim")?,
            field("act_dim")?,
        );
        let row_floats = 2 * o + a + 2;
        if bytes.len() != len * row_floats * 4 || len > capacity {
            return Err(format!(
                "replay payload of {} bytes does not hold {len} rows",
                bytes.len()
            ));
        }
        let floats: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        let mut buffer = Self::new(capacity, o, a);
        for row in floats.chunks_exact(row_floats) {
            buffer.push(&Transition {
                obs: &row[..o],
                action: &row[o..o + a],
                reward: row[o + a],
                next_obs: &row[o + a + 1..2 * o + a + 1],
                terminated: row[2 * o + a + 1] != 0.0,
            });
        }
        Ok(buffer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn push_n(buffer: &mut ReplayBuffer, range: std::ops::Range<usize>) {
        for k in range {
            let x = k as f32;
            buffer.push(&Transition {
                obs: &[x, x],
                action: &[-x],
                reward: x * 10.0,
                next_obs: &[x + 1.0, x + 1.0],
                terminated: k % 3 == 0,
            });
        }
    }

    #[test]
    fn ring_overwrites_oldest() {
        let mut b = ReplayBuffer::new(4, 2, 1);
        push_n(&mut b, 0..6);
        assert_eq!(b.len(), 4);
        let rewards: Vec<f32> = (0..4).map(|i| b.get(i).reward).collect();
        assert_eq!(rewards, [20.0, 30.0, 40.0, 50.0]);
        assert!(b.get(1).terminated && !b.get(0).terminated);
    }

    #[test]
    fn samples_are_consistent_rows_and_cover_the_buffer() {
        let mut b = ReplayBuffer::new(8, 2, 1);
        push_n(&mut b, 0..8);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let batch = b.sample(4000, &mut rng, Device::Cpu);
        let obs: Vec<f32> = Vec::try_from(batch.obs.select(1, 0)).unwrap();
        let act: Vec<f32> = Vec::try_from(batch.action.view([-1])).unwrap();
        let rew: Vec<f32> = Vec::try_from(&batch.reward).unwrap();
        let next: Vec<f32> = Vec::try_from(batch.next_obs.select(1, 1)).unwrap();
        let mut counts = [0usize; 8];
        for i in 0..4000 {
            assert_eq!(act[i], -obs[i]);
            assert_eq!(rew[i], obs[i] * 10.0);
            assert_eq!(next[i], obs[i] + 1.0);
            counts[obs[i] as usize] += 1;
        }
        // Uniform: 500 expected per row; a 5-sigma band is about +-110.
        assert!(
            counts.iter().all(|&c| (390..=610).contains(&c)),
            "{counts:?}"
        );
    }

    #[test]
    fn bytes_round_trip() {
        let mut b = ReplayBuffer::new(5, 2, 1);
        push_n(&mut b, 0..7);
        let (meta, bytes) = b.to_bytes();
        let c = ReplayBuffer::from_bytes(&meta, &bytes).unwrap();
        assert_eq!(c.len(), 5);
        for i in 0..5 {
            assert_eq!(b.get(i).obs, c.get(i).obs);
            assert_eq!(b.get(i).terminated, c.get(i).terminated);
        }
        assert!(ReplayBuffer::from_bytes(&meta, &bytes[1..]).is_err());
    }
}
