//! Times the parts of a SAC update (development aid: `cargo run --release --example profile_update`).
use std::time::Instant;
use tch::{Device, Kind, Tensor};

fn time(label: &str, n: usize, mut f: impl FnMut()) {
    for _ in 0..10 {
        f();
    }
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    println!(
        "{label:40} {:8.1} us",
        t.elapsed().as_secs_f64() * 1e6 / n as f64
    );
}

fn main() {
    let b = 256;
    let x = Tensor::randn([b, 18], (Kind::Float, Device::Cpu));
    let w1 = Tensor::randn([18, 256], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let w2 = Tensor::randn([256, 256], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let w1b = Tensor::randn([2, 18, 256], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let w2b = Tensor::randn([2, 256, 256], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let bias = Tensor::randn([2, 1, 256], (Kind::Float, Device::Cpu));
    time("mm 256x256x256 no grad", 200, || {
        tch::no_grad(|| {
            let _ = x.matmul(&w1).relu().matmul(&w2);
        });
    });
    time("bmm twin, expand", 200, || {
        tch::no_grad(|| {
            let h = x.unsqueeze(0).expand([2, b, -1], false);
            let _ = bias.baddbmm(&h, &w1b, 1, 1).relu().matmul(&w2b);
        });
    });
    time("bmm twin, contiguous", 200, || {
        tch::no_grad(|| {
            let h = x.unsqueeze(0).expand([2, b, -1], false).contiguous();
            let _ = bias.baddbmm(&h, &w1b, 1, 1).relu().bmm(&w2b);
        });
    });
    time("two separate mm", 200, || {
        tch::no_grad(|| {
            for _ in 0..2 {
                let _ = x.matmul(&w1).relu().matmul(&w2);
            }
        });
    });
    time("fwd+bwd single mlp", 200, || {
        let y = x.matmul(&w1).relu().matmul(&w2).sum(Kind::Float);
        y.backward();
    });
    time("fwd+bwd twin bmm", 200, || {
        let h = x.unsqueeze(0).expand([2, b, -1], false);
        let y = bias
            .baddbmm(&h, &w1b, 1, 1)
            .relu()
            .matmul(&w2b)
            .sum(Kind::Float);
        y.backward();
    });
    let xb = x.to_kind(Kind::BFloat16);
    let (w1h, w2h) = (w1.to_kind(Kind::BFloat16), w2.to_kind(Kind::BFloat16));
    time("bf16 mm no grad", 200, || {
        tch::no_grad(|| {
            let _ = xb.matmul(&w1h).relu().matmul(&w2h);
        });
    });
    time("bf16 mm incl. weight casts", 200, || {
        tch::no_grad(|| {
            let _ = xb
                .matmul(&w1.to_kind(Kind::BFloat16))
                .relu()
                .matmul(&w2.to_kind(Kind::BFloat16));
        });
    });
    time("bf16 fwd+bwd, fp32 master", 200, || {
        let y = x
            .to_kind(Kind::BFloat16)
            .matmul(&w1.to_kind(Kind::BFloat16))
            .relu()
            .matmul(&w2.to_kind(Kind::BFloat16))
            .to_kind(Kind::Float)
            .sum(Kind::Float);
        y.backward();
    });
    let w2bh = w2b.to_kind(Kind::BFloat16);
    let hb = Tensor::randn([2, b, 256], (Kind::BFloat16, Device::Cpu));
    time("bf16 bmm twin 256", 200, || {
        tch::no_grad(|| {
            let _ = hb.bmm(&w2bh);
        });
    });
    let hb2 = Tensor::randn([b, 256], (Kind::BFloat16, Device::Cpu));
    let h2 = Tensor::randn([b, 256], (Kind::Float, Device::Cpu));
    time("fp32 mm 256^3", 200, || {
        tch::no_grad(|| {
            let _ = h2.matmul(&w2);
        });
    });
    time("bf16 mm 256^3", 200, || {
        tch::no_grad(|| {
            let _ = hb2.matmul(&w2h);
        });
    });
    time("bf16 mm 256^3 w transposed", 200, || {
        tch::no_grad(|| {
            let _ = hb2.matmul(&w2h.tr());
        });
    });
    time("bf16 mm 256x18x256", 200, || {
        tch::no_grad(|| {
            let _ = xb.matmul(&w1h);
        });
    });
    let x32 = Tensor::randn([b, 32], (Kind::BFloat16, Device::Cpu));
    let w32 = Tensor::randn([32, 256], (Kind::BFloat16, Device::Cpu));
    time("bf16 mm 256x32x256", 200, || {
        tch::no_grad(|| {
            let _ = x32.matmul(&w32);
        });
    });
    time("fp32 mm 256x18x256", 200, || {
        tch::no_grad(|| {
            let _ = x.matmul(&w1);
        });
    });
    let mut p = Tensor::randn([256, 256], (Kind::Float, Device::Cpu));
    let mut m = Tensor::zeros([256, 256], (Kind::Float, Device::Cpu));
    let g = Tensor::randn([256, 256], (Kind::Float, Device::Cpu));
    time("lerp_ 64k", 1000, || {
        let _ = m.lerp_(&g, 0.1);
    });
    time("addcdiv_ 64k", 1000, || {
        let _ = p.addcdiv_(&m, &g);
    });
    time("tiny op (1 elt add)", 1000, || {
        let _ = Tensor::from(1.0f32) + 1.0;
    });
}
