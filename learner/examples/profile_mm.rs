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
    let bf = (Kind::BFloat16, Device::Cpu);
    let x = Tensor::randn([256, 256], bf);
    let w = Tensor::randn([256, 256], bf);
    let b = Tensor::randn([256], bf);
    tch::no_grad(|| {
        time("bf16 linear+bias", 300, || {
            let _ = x.linear(&w, Some(&b));
        });
        time("bf16 linear no bias", 300, || {
            let _ = x.linear::<Tensor>(&w, None);
        });
        time("bf16 matmul w.t()", 300, || {
            let _ = x.matmul(&w.tr());
        });
        time("bf16 matmul w", 300, || {
            let _ = x.matmul(&w);
        });
        time("bf16 addmm", 300, || {
            let _ = b.addmm(&x, &w);
        });
        let x3 = Tensor::randn([2, 256, 256], bf);
        let w3 = Tensor::randn([2, 256, 256], bf);
        let b3 = Tensor::randn([2, 1, 256], bf);
        time("bf16 bmm", 300, || {
            let _ = x3.bmm(&w3);
        });
        time("bf16 baddbmm", 300, || {
            let _ = b3.baddbmm(&x3, &w3, 1, 1);
        });
        time("bf16 bmm + bias", 300, || {
            let _ = x3.bmm(&w3) + &b3;
        });
        let xe = x.unsqueeze(0).expand([2, 256, 256], false);
        time("bf16 bmm expanded input", 300, || {
            let _ = xe.bmm(&w3);
        });
        let f = (Kind::Float, Device::Cpu);
        let (x3f, w3f, b3f) = (
            x3.to_kind(Kind::Float),
            w3.to_kind(Kind::Float),
            b3.to_kind(Kind::Float),
        );
        time("f32 baddbmm", 300, || {
            let _ = b3f.baddbmm(&x3f, &w3f, 1, 1);
        });
        let _ = f;
    });
}
