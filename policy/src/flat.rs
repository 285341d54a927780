//! Parameters that live in one contiguous buffer.
//!
//! Each parameter stays an ordinary leaf tensor (a VarStore variable, saved and loaded by name),
//! but its storage is re-pointed into a slice of one flat buffer. Optimiser steps and Polyak
//! averaging then run as a handful of ops over the whole network instead of a handful per
//! parameter; at the sizes of SAC's networks on a CPU, per-op overhead is a large share of an
//! update.

use tch::{Kind, Tensor};

pub struct FlatParams {
    /// All parameters, concatenated (1-D, no gradient).
    pub flat: Tensor,
    /// The parameters themselves (leaves that require gradients), in order.
    pub params: Vec<Tensor>,
}

impl FlatParams {
    /// Moves the storage of `params` into one flat buffer; values are kept.
    pub fn adopt(mut params: Vec<Tensor>) -> Self {
        let flat = tch::no_grad(|| {
            Tensor::cat(
                &params
                    .iter()
                    .map(|p| p.detach().flatten(0, -1))
                    .collect::<Vec<_>>(),
                0,
            )
        });
        let mut offset = 0;
        for p in &mut params {
            let n = p.numel() as i64;
            let view = flat.narrow(0, offset, n).view(p.size().as_slice());
            p.set_data(&view);
            offset += n;
        }
        Self { flat, params }
    }

    pub fn numel(&self) -> i64 {
        self.flat.size()[0]
    }

    /// Concatenates per-parameter gradients (in `params` order) into one flat tensor.
    pub fn flatten_grads(grads: &[Tensor]) -> Tensor {
        Tensor::cat(
            &grads.iter().map(|g| g.flatten(0, -1)).collect::<Vec<_>>(),
            0,
        )
    }

    pub fn kind(&self) -> Kind {
        self.flat.kind()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn parameters_share_the_flat_storage() {
        let a = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0])
            .view([2, 2])
            .set_requires_grad(true);
        let b = Tensor::from_slice(&[5.0f32]).set_requires_grad(true);
        let mut fp = FlatParams::adopt(vec![a.shallow_clone(), b.shallow_clone()]);
        assert_eq!(
            Vec::<f32>::try_from(&fp.flat).unwrap(),
            [1.0, 2.0, 3.0, 4.0, 5.0]
        );
        tch::no_grad(|| {
            let _ = fp.flat.g_mul_scalar_(2.0);
        });
        assert_eq!(
            Vec::<f32>::try_from(a.flatten(0, -1)).unwrap(),
            [2.0, 4.0, 6.0, 8.0]
        );
        assert_eq!(b.double_value(&[0]), 10.0);
        // Still leaves with gradients.
        let loss = (&a * 3.0).sum(Kind::Float) + &b;
        let grads = Tensor::run_backward(&[loss], &[&a, &b], false, false);
        let flat = FlatParams::flatten_grads(&grads);
        assert_eq!(
            Vec::<f32>::try_from(&flat).unwrap(),
            [3.0, 3.0, 3.0, 3.0, 1.0]
        );
        let _ = Device::Cpu;
    }
}
