//! The matrix products of a hand-written update (`grads.rs`) and the library that runs the
//! large f32 ones.
//!
//! libtorch runs f32 products on MKL and bf16 ones on oneDNN. MKL takes its AVX2 kernel on
//! every AMD CPU, AVX-512 ones included. `SELFTRANSFER_GEMM` picks the library of the f32
//! products: `mkl` (libtorch's calls), `onednn` (oneDNN's inner product for the large ones, with
//! conversions to and from its tensors), `rust-gemm` (the `gemm` crate, which reads the tensors
//! in place at any strides and picks its AVX-512 or AVX2 kernel at run time) or `auto`
//! (`rust-gemm` on AMD CPUs with AVX-512, MKL elsewhere). On an AMD EPYC Zen 5, one thread, the
//! 256-wide products of an update ran at 147-190 GFLOPS on the gemm crate, 78-144 on oneDNN
//! (conversions included) and 73-85 on MKL, in the same rounds (`bench sac`'s product table;
//! docs/ARCHITECTURE.md, "The gemm crate"). The libraries agree up to rounding, so the choice
//! is part of a run's identity the way its thread count is.
//!
//! Each function here computes what the libtorch call of the same name does, with the same
//! operands; on MKL it is that call, except for f32 matrix-vector and outer products
//! ([`is_vector_product`]), which take libtorch's vector kernels.

#[cfg(test)]
use std::cell::Cell;
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tch::{Device, Kind, Tensor};

/// The environment variable that picks the library of the large f32 products.
pub const GEMM_ENV: &str = "SELFTRANSFER_GEMM";

/// Products with any dimension (rows, inner or output) below this stay on MKL: at SAC's input
/// and output layers oneDNN was no faster (95.2 against 94.6 GFLOPS at k = 15) or slower (18.7
/// against 27.1 at n = 3), the conversions included or not (the probe above).
pub(crate) const ONEDNN_MIN_DIM: i64 = 64;

/// The library of an update's large f32 products.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gemm {
    Mkl,
    Onednn,
    /// The `gemm` crate's kernels ([`rust_gemm`]).
    RustGemm,
}

impl Gemm {
    /// The name `SELFTRANSFER_GEMM` takes and logs print.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mkl => "mkl",
            Self::Onednn => "onednn",
            Self::RustGemm => "rust-gemm",
        }
    }

    /// `auto`'s choice on this CPU: the gemm crate where MKL would leave AVX-512 unused (the
    /// only kind it was measured on), MKL elsewhere.
    fn auto() -> Gemm {
        if amd_with_avx512() {
            Self::RustGemm
        } else {
            Self::Mkl
        }
    }

    /// The library in use and whether `SELFTRANSFER_GEMM` forced it (`auto`'s choice when it
    /// is unset or `auto`). Decided once per process; a bad value is an error (binaries check
    /// it at start-up).
    fn chosen() -> Result<(Gemm, bool), String> {
        static CHOSEN: OnceLock<Result<(Gemm, bool), String>> = OnceLock::new();
        CHOSEN
            .get_or_init(|| {
                let Ok(name) = std::env::var(GEMM_ENV) else {
                    return Ok((Self::auto(), false));
                };
                match name.trim() {
                    "auto" => Ok((Self::auto(), false)),
                    "mkl" => Ok((Self::Mkl, true)),
                    "onednn" => Ok((Self::Onednn, true)),
                    "rust-gemm" => Ok((Self::RustGemm, true)),
                    _ => Err(format!(
                        "{GEMM_ENV}={name:?}: not a library (auto, mkl, onednn or rust-gemm)"
                    )),
                }
            })
            .clone()
    }

    /// The library in use (see [`describe_gemm`]), panicking on a bad `SELFTRANSFER_GEMM`.
    pub fn current() -> Gemm {
        Self::chosen()
            .map(|(gemm, _)| gemm)
            .unwrap_or_else(|e| panic!("{e}"))
    }
}

/// Whether this is an AMD CPU with AVX-512 (where MKL stays on AVX2 and oneDNN does not).
fn amd_with_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        let id = std::arch::x86_64::__cpuid(0);
        let vendor: Vec<u8> = [id.ebx, id.edx, id.ecx]
            .iter()
            .flat_map(|r| r.to_le_bytes())
            .collect();
        vendor == b"AuthenticAMD" && selftransfer_policy::cpu_has_avx512()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The library of the large f32 products and why, for start-up checks and logs.
pub fn describe_gemm() -> Result<String, String> {
    let (gemm, forced) = Gemm::chosen()?;
    let how = if forced {
        format!("forced by {GEMM_ENV}")
    } else if gemm != Gemm::Mkl {
        "auto: an AMD CPU with AVX-512, where MKL runs AVX2".to_owned()
    } else {
        "auto".to_owned()
    };
    Ok(format!("f32 update products: {} ({how})", gemm.name()))
}

/// Whether `a . b` (`a [.., m, k]`, `b [.., k, n]`, the same leading dimensions) goes to
/// oneDNN. Checked before any view is made, so the MKL calls cost what libtorch's alone do.
pub(crate) fn on_onednn(gemm: Gemm, a: &Tensor, b: &Tensor) -> bool {
    if gemm != Gemm::Onednn || a.kind() != Kind::Float || b.kind() != Kind::Float {
        return false;
    }
    let (m, k, n) = dims(a, b);
    m.min(k).min(n) >= ONEDNN_MIN_DIM
}

/// Whether `a . b` goes to the gemm crate: f32 CPU operands of any size but zero.
fn on_rust_gemm(gemm: Gemm, a: &Tensor, b: &Tensor) -> bool {
    let f32_cpu = |t: &Tensor| t.kind() == Kind::Float && t.device() == Device::Cpu;
    let (m, k, n) = dims(a, b);
    gemm == Gemm::RustGemm && f32_cpu(a) && f32_cpu(b) && m.min(k).min(n) > 0
}

/// `(m, k, n)` of `a [.., m, k] . b [.., k, n]`.
fn dims(a: &Tensor, b: &Tensor) -> (i64, i64, i64) {
    let (a, b) = (a.size(), b.size());
    (a[a.len() - 2], a[a.len() - 1], b[b.len() - 1])
}

/// Whether `a . b` is an f32 matrix times a vector (`n = 1`) or an f32 outer product
/// (`k = 1`), which [`vector_product`] computes (on `Gemm::RustGemm`, the outer products
/// only). libtorch's f32 matrix kernels take these slowly: at the critics' output layer
/// (`[2, 256, 256] . [2, 256, 1]`, its weight gradient and the `k = 1` product of its backward
/// pass) a call ran at 1.2-2.0 GFLOPS, 130-220 us, about 10% of an f32 update;
/// `vector_product` took 25-43 us (`bench sac`'s product shapes, AMD EPYC Zen 5, one thread).
/// In bf16, libtorch's `mv` was the slower (133 against 56-83 us), so bf16 products keep
/// libtorch's matrix calls.
pub(crate) fn is_vector_product(a: &Tensor, b: &Tensor) -> bool {
    let (_, k, n) = dims(a, b);
    (k == 1 || n == 1) && a.kind() == Kind::Float && b.kind() == Kind::Float
}

/// `a . b` for [`is_vector_product`]'s shapes, `a [(c,) m, k]`, `b [(c,) k, n]`: with `k = 1`
/// the broadcast multiply `a b` (each output one product, as in a matrix kernel), with `n = 1`
/// one `mv` per leading index.
fn vector_product(a: &Tensor, b: &Tensor) -> Tensor {
    let (_, k, _) = dims(a, b);
    if k == 1 {
        return a * b;
    }
    let column = |b: &Tensor| b.select(-1, 0);
    if a.dim() == 2 {
        return a.mv(&column(b)).unsqueeze(-1);
    }
    let each: Vec<Tensor> = (0..a.size()[0])
        .map(|i| a.select(0, i).mv(&column(&b.select(0, i))))
        .collect();
    Tensor::stack(&each, 0).unsqueeze(-1)
}

/// The kernels a product takes, decided once per call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Route {
    /// [`vector_product`] ([`is_vector_product`]'s shapes).
    Vector,
    /// oneDNN's inner product ([`on_onednn`]'s shapes).
    Onednn,
    /// The gemm crate ([`rust_gemm`]).
    RustGemm,
    /// libtorch's call of the same name (MKL in f32, oneDNN in bf16).
    Libtorch,
}

impl Route {
    fn of(gemm: Gemm, a: &Tensor, b: &Tensor) -> Route {
        let (_, k, _) = dims(a, b);
        // The gemm crate takes matrix-vector products too (single products, one thread, Zen 5:
        // 28-34 GFLOPS against `mv`'s 13-14), not outer products (17 against the broadcast's 27).
        if on_rust_gemm(gemm, a, b) && k > 1 {
            Self::RustGemm
        } else if is_vector_product(a, b) {
            Self::Vector
        } else if on_onednn(gemm, a, b) {
            Self::Onednn
        } else {
            Self::Libtorch
        }
    }

    /// The name [`ProductClock`] reports.
    fn name(self) -> &'static str {
        match self {
            Self::Vector => "vector",
            Self::Onednn => "onednn",
            Self::RustGemm => "rust-gemm",
            Self::Libtorch => "libtorch",
        }
    }
}

#[cfg(test)]
thread_local! {
    /// The floating-point operations of the products this thread has run (tests only: they
    /// check `grads::update_flops` against it).
    pub(crate) static FLOPS: Cell<u64> = const { Cell::new(0) };
}

/// Adds `a . b`'s `2 c m k n` operations to [`FLOPS`].
#[cfg(test)]
fn count(a: &Tensor, b: &Tensor) {
    let (a, b) = (a.size(), b.size());
    let ops = 2 * a.iter().product::<i64>() * b[b.len() - 1];
    FLOPS.with(|f| f.set(f.get() + ops as u64));
}

/// Outside tests nothing is counted.
#[cfg(not(test))]
#[inline(always)]
fn count(_: &Tensor, _: &Tensor) {}

static CLOCK_ON: AtomicBool = AtomicBool::new(false);
static CLOCK: Mutex<BTreeMap<ProductShape, CallTotals>> = Mutex::new(BTreeMap::new());
static PHASES: Mutex<BTreeMap<&'static str, CallTotals>> = Mutex::new(BTreeMap::new());

/// One kind of product an update runs: the call, `a [c, m, k] . b [c, k, n]` (`c` = 1 for the
/// unbatched calls), whether each operand is a transposed view, and the route it takes:
/// `vector` ([`is_vector_product`]), `onednn` (the large f32 ones on `Gemm::Onednn`),
/// `rust-gemm` (f32 on `Gemm::RustGemm`) or `libtorch` (libtorch's call: MKL in f32, oneDNN in
/// bf16).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct ProductShape {
    pub op: &'static str,
    pub cmkn: [i64; 4],
    pub transposed: [bool; 2],
    pub route: &'static str,
}

impl ProductShape {
    /// Its floating-point operations, two per multiply-add.
    pub fn flops(&self) -> u64 {
        2 * self.cmkn.iter().product::<i64>() as u64
    }
}

/// The calls of one [`ProductShape`] or phase and the time spent in them.
#[derive(Clone, Copy, Debug, Default)]
pub struct CallTotals {
    pub calls: u64,
    pub time: Duration,
}

/// The time the hand-written update spends in its matrix products (each function of this
/// module, conversions to and from oneDNN included), per product shape and summed over the
/// threads that call them, and in each of its phases ([`phase`]): `bench sac`'s split of an
/// update. Process-wide; while it is off, a product or a phase pays one relaxed load.
pub struct ProductClock;

/// What [`ProductClock`] counted between `start` and `stop`.
#[derive(Clone, Debug, Default)]
pub struct ClockTotals {
    /// Per product shape.
    pub products: Vec<(ProductShape, CallTotals)>,
    /// Per phase of the update, the wall time on the thread that ran it: `noise` (the draws of
    /// eps), `gradients` (on the updating thread: both chains and both optimiser steps),
    /// `policy chain` and `critic chain` (each on its own thread when they run side by side),
    /// `actor step` and `critic step` (Adam, and for the critics the Polyak step of their
    /// targets, each after its chain), and side by side only `critic chain waits for a'`
    /// (inside the critic chain) and `policy chain waits for the critic chain`.
    pub phases: Vec<(&'static str, CallTotals)>,
}

impl ProductClock {
    /// Clears the totals and starts counting.
    pub fn start() {
        CLOCK.lock().unwrap_or_else(|e| e.into_inner()).clear();
        PHASES.lock().unwrap_or_else(|e| e.into_inner()).clear();
        CLOCK_ON.store(true, Ordering::Relaxed);
    }

    /// Stops counting; returns the totals of each shape and phase since `start`.
    pub fn stop() -> ClockTotals {
        CLOCK_ON.store(false, Ordering::Relaxed);
        fn take<K, V>(m: &Mutex<BTreeMap<K, V>>) -> BTreeMap<K, V> {
            std::mem::take(&mut *m.lock().unwrap_or_else(|e| e.into_inner()))
        }
        ClockTotals {
            products: take(&CLOCK).into_iter().collect(),
            phases: take(&PHASES).into_iter().collect(),
        }
    }
}

/// Runs `f`, one phase of an update (a name of [`ClockTotals::phases`]), on the
/// [`ProductClock`] when it is on.
#[inline]
pub(crate) fn phase<T>(name: &'static str, f: impl FnOnce() -> T) -> T {
    if !CLOCK_ON.load(Ordering::Relaxed) {
        return f();
    }
    let start = Instant::now();
    let out = f();
    add_call(&PHASES, name, start.elapsed());
    out
}

/// Counts one call of `key` that took `time` on one of the clock's maps.
fn add_call<K: Ord>(totals: &Mutex<BTreeMap<K, CallTotals>>, key: K, time: Duration) {
    let mut totals = totals.lock().unwrap_or_else(|e| e.into_inner());
    let entry = totals.entry(key).or_default();
    entry.calls += 1;
    entry.time += time;
}

/// Whether a matrix (the last two dimensions) is a transposed view: unit stride across rows.
fn is_transposed(t: &Tensor) -> bool {
    let (size, stride) = (t.size(), t.stride());
    let r = size.len();
    size[r - 2] > 1 && stride[r - 2] == 1 && stride[r - 1] != 1
}

/// Runs one product `a . b` (the operands as the caller passed them) on its `route`, on the
/// [`ProductClock`] when it is on. libtorch's CPU ops return when their result is computed, so
/// the wall time of the call is the product's.
#[inline]
fn clocked(
    op: &'static str,
    route: Route,
    a: &Tensor,
    b: &Tensor,
    product: impl FnOnce() -> Tensor,
) -> Tensor {
    if !CLOCK_ON.load(Ordering::Relaxed) {
        return product();
    }
    let start = Instant::now();
    let out = product();
    let time = start.elapsed();
    let (m, k, n) = dims(a, b);
    let c = if a.dim() == 3 { a.size()[0] } else { 1 };
    let shape = ProductShape {
        op,
        cmkn: [c, m, k, n],
        transposed: [is_transposed(a), is_transposed(b)],
        route: route.name(),
    };
    add_call(&CLOCK, shape, time);
    out
}

/// `x . w^T (+ bias)` on oneDNN: `x [m, k]`, `w [n, k]`, `bias [n]`.
fn onednn_linear(x: &Tensor, w: &Tensor, bias: Option<&Tensor>) -> Tensor {
    x.to_mkldnn().mkldnn_linear(w, bias).to_dense(None, false)
}

/// `bias + a . b` (`a . b` without a bias) on the gemm crate's kernels: f32 CPU operands
/// `a [(c,) m, k]`, `b [(c,) k, n]` at any strides (transposed views are read in place),
/// `bias` broadcastable to the output `[(c,) m, n]`. The kernels run on the calling thread, or
/// split over as many threads as libtorch has on it (where MKL would split too).
fn rust_gemm(a: &Tensor, b: &Tensor, bias: Option<&Tensor>) -> Tensor {
    let parallelism = match tch::get_num_threads() {
        threads if threads > 1 => gemm::Parallelism::Rayon(threads as usize),
        _ => gemm::Parallelism::None,
    };
    rust_gemm_split(a, b, bias, parallelism)
}

/// [`rust_gemm`] on the given threads.
fn rust_gemm_split(
    a: &Tensor,
    b: &Tensor,
    bias: Option<&Tensor>,
    parallelism: gemm::Parallelism,
) -> Tensor {
    let (a_size, b_size) = (a.size(), b.size());
    let rank = a_size.len();
    // The kernels read what the shapes say: a mismatch libtorch would refuse must not reach them.
    assert!(
        b_size.len() == rank
            && (rank == 2 || (rank == 3 && a_size[0] == b_size[0]))
            && a_size[rank - 1] == b_size[rank - 2],
        "rust_gemm: {a_size:?} . {b_size:?} is not a (batched) matrix product"
    );
    let (m, k, n) = (a_size[rank - 2], a_size[rank - 1], b_size[rank - 1]);
    let batched = rank == 3;
    let matrices = if batched { a_size[0] } else { 1 };
    // `a`'s shape with `n` columns.
    let mut shape = a_size;
    shape[rank - 1] = n;
    let mut out = Tensor::empty(&shape, (Kind::Float, Device::Cpu));
    if let Some(bias) = bias {
        out.copy_(&bias.expand(&shape, false));
    }
    // Row and column strides of a matrix, and the step between a batch's matrices.
    let strides = |t: &Tensor| {
        let s = t.stride();
        let r = s.len();
        let step = if batched { s[0] as isize } else { 0 };
        (s[r - 2] as isize, s[r - 1] as isize, step)
    };
    let ((a_rs, a_cs, a_step), (b_rs, b_cs, b_step), (o_rs, o_cs, o_step)) =
        (strides(a), strides(b), strides(&out));
    let (a_ptr, b_ptr) = (a.data_ptr() as *const f32, b.data_ptr() as *const f32);
    let out_ptr = out.data_ptr() as *mut f32;
    for i in 0..matrices as isize {
        // SAFETY: `a`, `b` and `out` are f32 CPU tensors (`on_rust_gemm`); a tensor's data
        // pointer and element strides address each of its elements, and matrix `i` starts
        // `i` leading strides on. `out` is new, so no operand overlaps it. The kernels read
        // `out` only with a bias, which was copied into it.
        unsafe {
            gemm::gemm(
                m as usize,
                n as usize,
                k as usize,
                out_ptr.offset(i * o_step),
                o_cs,
                o_rs,
                bias.is_some(),
                a_ptr.offset(i * a_step),
                a_cs,
                a_rs,
                b_ptr.offset(i * b_step),
                b_cs,
                b_rs,
                1.0,
                1.0,
                false,
                false,
                false,
                parallelism,
            );
        }
    }
    out
}

/// `a . b`: `a [m, k]`, `b [k, n]`.
pub(crate) fn mm(gemm: Gemm, a: &Tensor, b: &Tensor) -> Tensor {
    count(a, b);
    let route = Route::of(gemm, a, b);
    clocked("mm", route, a, b, || match route {
        Route::Vector => vector_product(a, b),
        Route::Onednn => onednn_linear(a, &b.tr(), None),
        Route::RustGemm => rust_gemm(a, b, None),
        Route::Libtorch => a.mm(b),
    })
}

/// `bias + a . b`: `bias [n]`, `a [m, k]`, `b [k, n]`.
pub(crate) fn addmm(gemm: Gemm, bias: &Tensor, a: &Tensor, b: &Tensor) -> Tensor {
    count(a, b);
    let route = Route::of(gemm, a, b);
    clocked("addmm", route, a, b, || match route {
        Route::Vector => vector_product(a, b) + bias,
        Route::Onednn => {
            debug_assert_eq!(bias.size(), [b.size()[1]], "one bias per output");
            onednn_linear(a, &b.tr(), Some(bias))
        }
        Route::RustGemm => rust_gemm(a, b, Some(bias)),
        Route::Libtorch => bias.addmm(a, b),
    })
}

/// `a . b` per leading index: `a [c, m, k]`, `b [c, k, n]`.
pub(crate) fn bmm(gemm: Gemm, a: &Tensor, b: &Tensor) -> Tensor {
    count(a, b);
    let route = Route::of(gemm, a, b);
    clocked("bmm", route, a, b, || match route {
        Route::Vector => vector_product(a, b),
        Route::Onednn => {
            let each: Vec<Tensor> = (0..a.size()[0])
                .map(|i| onednn_linear(&a.select(0, i), &b.select(0, i).tr(), None))
                .collect();
            Tensor::stack(&each, 0)
        }
        Route::RustGemm => rust_gemm(a, b, None),
        Route::Libtorch => a.bmm(b),
    })
}

/// `bias + a . b` per leading index: `bias [c, 1, n]`, `a [c, m, k]`, `b [c, k, n]`.
pub(crate) fn baddbmm(gemm: Gemm, bias: &Tensor, a: &Tensor, b: &Tensor) -> Tensor {
    count(a, b);
    let route = Route::of(gemm, a, b);
    clocked("baddbmm", route, a, b, || match route {
        Route::Vector => vector_product(a, b) + bias,
        Route::Onednn => {
            let (c, n) = (b.size()[0], b.size()[2]);
            debug_assert_eq!(bias.size(), [c, 1, n], "one bias per output and index");
            let each: Vec<Tensor> = (0..c)
                .map(|i| {
                    let bias_i = bias.select(0, i).view([-1]);
                    onednn_linear(&a.select(0, i), &b.select(0, i).tr(), Some(&bias_i))
                })
                .collect();
            Tensor::stack(&each, 0)
        }
        Route::RustGemm => rust_gemm(a, b, Some(bias)),
        Route::Libtorch => bias.baddbmm(a, b, 1, 1),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// `x` and `y` have one shape and agree up to f32 rounding, `y` not all zero.
    fn close(what: &str, x: &Tensor, y: &Tensor) {
        assert_eq!(x.size(), y.size(), "{what}");
        let scale = y.abs().max().double_value(&[]);
        let diff = (x - y).abs().max().double_value(&[]);
        assert!(scale > 0.0, "{what}: zero");
        assert!(diff <= 1e-5 * scale, "{what}: {diff} apart (scale {scale})");
    }

    /// Every product on both libraries, large (oneDNN) and small (MKL either way) shapes,
    /// contiguous and transposed operands: the same values up to f32 rounding.
    #[test]
    fn onednn_products_equal_mkl_ones() {
        selftransfer_policy::with_torch_seed(3, || {
            let opts = (Kind::Float, Device::Cpu);
            for (m, k, n) in [
                (256, 256, 256),
                (128, 96, 64),
                (256, 18, 256),
                (256, 256, 1),
            ] {
                let a = Tensor::randn([m, k], opts);
                let b = Tensor::randn([k, n], opts);
                let large = m.min(k).min(n) >= ONEDNN_MIN_DIM;
                assert_eq!(on_onednn(Gemm::Onednn, &a, &b), large, "{m}x{k}x{n} routes");
                assert!(!on_onednn(Gemm::Mkl, &a, &b));
                let bias = Tensor::randn([n], opts);
                let at = Tensor::randn([k, m], opts).tr(); // transposed operands, as in backward passes
                let bt = Tensor::randn([n, k], opts).tr();
                for (what, x, y) in [
                    ("mm", mm(Gemm::Onednn, &a, &b), a.mm(&b)),
                    ("mm of transposes", mm(Gemm::Onednn, &at, &bt), at.mm(&bt)),
                    (
                        "addmm",
                        addmm(Gemm::Onednn, &bias, &a, &b),
                        bias.addmm(&a, &b),
                    ),
                ] {
                    close(&format!("{what} {m}x{k}x{n}"), &x, &y);
                }
                let a2 = Tensor::randn([2, m, k], opts);
                let b2 = Tensor::randn([2, n, k], opts).transpose(1, 2);
                let bias2 = Tensor::randn([2, 1, n], opts);
                let routes = on_onednn(Gemm::Onednn, &a2, &b2);
                assert_eq!(routes, large, "batched {m}x{k}x{n} routes");
                close(
                    &format!("bmm {m}x{k}x{n}"),
                    &bmm(Gemm::Onednn, &a2, &b2),
                    &a2.bmm(&b2),
                );
                close(
                    &format!("baddbmm {m}x{k}x{n}"),
                    &baddbmm(Gemm::Onednn, &bias2, &a2, &b2),
                    &bias2.baddbmm(&a2, &b2, 1, 1),
                );
            }
        })
    }

    /// Matrix-vector (`n = 1`) and outer (`k = 1`) products, as the critics' output layer makes
    /// them, plain and transposed, with and without a bias: libtorch's values up to rounding,
    /// on either library, in f32 on the vector kernels and in bf16 on libtorch's own calls.
    #[test]
    fn vector_products_equal_libtorchs_calls() {
        selftransfer_policy::with_torch_seed(5, || {
            for (kind, tol) in [(Kind::Float, 1e-5), (Kind::BFloat16, 2e-2)] {
                let opts = (kind, Device::Cpu);
                let close = |what: &str, x: &Tensor, y: &Tensor| {
                    assert_eq!(x.size(), y.size(), "{what}");
                    assert_eq!(x.kind(), y.kind(), "{what}");
                    let (x, y) = (x.to_kind(Kind::Float), y.to_kind(Kind::Float));
                    let scale = y.abs().max().double_value(&[]);
                    let diff = (&x - &y).abs().max().double_value(&[]);
                    assert!(
                        diff <= tol * scale,
                        "{what} {kind:?}: {diff} apart (scale {scale})"
                    );
                };
                for (m, k, n) in [(256, 256, 1), (256, 1, 256), (7, 1, 1)] {
                    let a = Tensor::randn([2, m, k], opts);
                    let b = Tensor::randn([2, k, n], opts);
                    assert_eq!(is_vector_product(&a, &b), kind == Kind::Float);
                    let at = Tensor::randn([2, k, m], opts).transpose(1, 2);
                    let bt = Tensor::randn([2, n, k], opts).transpose(1, 2);
                    let bias = Tensor::randn([2, 1, n], opts);
                    for gemm in [Gemm::Mkl, Gemm::Onednn, Gemm::RustGemm] {
                        let what = format!("{m}x{k}x{n} {}", gemm.name());
                        close(&what, &bmm(gemm, &a, &b), &a.bmm(&b));
                        close(&what, &bmm(gemm, &at, &bt), &at.bmm(&bt));
                        close(
                            &what,
                            &baddbmm(gemm, &bias, &at, &b),
                            &bias.baddbmm(&at, &b, 1, 1),
                        );
                        let (a0, b0, bt0) = (a.select(0, 0), b.select(0, 0), bt.select(0, 0));
                        let bias0 = bias.select(0, 0).view([-1]);
                        close(&what, &mm(gemm, &a0, &bt0), &a0.mm(&bt0));
                        close(
                            &what,
                            &addmm(gemm, &bias0, &a0, &b0),
                            &bias0.addmm(&a0, &b0),
                        );
                    }
                }
            }
        })
    }

    #[test]
    fn mkl_products_are_libtorchs_calls() {
        selftransfer_policy::with_torch_seed(4, || {
            let opts = (Kind::Float, Device::Cpu);
            let (a, b) = (
                Tensor::randn([256, 256], opts),
                Tensor::randn([256, 256], opts),
            );
            assert!(mm(Gemm::Mkl, &a, &b).equal(&a.mm(&b)));
            let (a2, b2) = (
                a.unsqueeze(0).repeat([2, 1, 1]),
                b.unsqueeze(0).repeat([2, 1, 1]),
            );
            let bias2 = Tensor::randn([2, 1, 256], opts);
            assert!(baddbmm(Gemm::Mkl, &bias2, &a2, &b2).equal(&bias2.baddbmm(&a2, &b2, 1, 1)));
        })
    }

    #[test]
    fn bf16_products_stay_on_libtorchs_calls() {
        let opts = (Kind::BFloat16, Device::Cpu);
        let (a, b) = (
            Tensor::ones([128, 128], opts),
            Tensor::ones([128, 128], opts),
        );
        assert!(!on_onednn(Gemm::Onednn, &a, &b));
        assert!(mm(Gemm::Onednn, &a, &b).equal(&a.mm(&b)));
        assert!(!on_rust_gemm(Gemm::RustGemm, &a, &b));
        assert!(mm(Gemm::RustGemm, &a, &b).equal(&a.mm(&b)));
    }

    /// Every product on the gemm crate, at the update's shapes and uneven small ones,
    /// contiguous and transposed operands, with and without a bias, unbatched and batched:
    /// libtorch's values up to f32 rounding; split over two threads, its own values exactly.
    #[test]
    fn rust_gemm_products_equal_libtorchs_calls() {
        selftransfer_policy::with_torch_seed(6, || {
            let opts = (Kind::Float, Device::Cpu);
            for (m, k, n) in [
                (256, 256, 256),
                (256, 14, 256),
                (256, 256, 6),
                (7, 3, 5),
                (1, 9, 2),
            ] {
                let a = Tensor::randn([m, k], opts);
                let b = Tensor::randn([k, n], opts);
                assert!(on_rust_gemm(Gemm::RustGemm, &a, &b), "{m}x{k}x{n} routes");
                assert!(!on_rust_gemm(Gemm::Mkl, &a, &b) && !on_rust_gemm(Gemm::Onednn, &a, &b));
                let at = Tensor::randn([k, m], opts).tr();
                let bt = Tensor::randn([n, k], opts).tr();
                let bias = Tensor::randn([n], opts);
                let a2 = Tensor::randn([2, k, m], opts).transpose(1, 2);
                let b2 = Tensor::randn([2, k, n], opts);
                let bias2 = Tensor::randn([2, 1, n], opts);
                let what = |op: &str| format!("{op} {m}x{k}x{n}");
                let g = Gemm::RustGemm;
                close(&what("mm"), &mm(g, &a, &b), &a.mm(&b));
                close(&what("mm of transposes"), &mm(g, &at, &bt), &at.mm(&bt));
                close(
                    &what("addmm"),
                    &addmm(g, &bias, &at, &b),
                    &bias.addmm(&at, &b),
                );
                close(&what("bmm"), &bmm(g, &a2, &b2), &a2.bmm(&b2));
                close(
                    &what("baddbmm"),
                    &baddbmm(g, &bias2, &a2, &b2),
                    &bias2.baddbmm(&a2, &b2, 1, 1),
                );
                // Split over two threads (the products of a serial update on two libtorch
                // threads): its own values on one thread, bit for bit.
                let one = rust_gemm_split(&a2, &b2, Some(&bias2), gemm::Parallelism::None);
                let two = rust_gemm_split(&a2, &b2, Some(&bias2), gemm::Parallelism::Rayon(2));
                assert!(one.equal(&two), "{} split in two", what("baddbmm"));
            }
        })
    }

    /// The gemm crate reads what the shapes say, so a product libtorch would refuse stops
    /// before it reaches the kernels.
    #[test]
    #[should_panic(expected = "is not a (batched) matrix product")]
    fn rust_gemm_refuses_mismatched_shapes() {
        let opts = (Kind::Float, Device::Cpu);
        let _ = mm(
            Gemm::RustGemm,
            &Tensor::ones([4, 3], opts),
            &Tensor::ones([5, 2], opts),
        );
    }

    /// `rust_gemm` writes its output into uninitialised memory and relies on the gemm crate
    /// not reading the destination when told not to: a destination full of NaN stays out of
    /// the result.
    #[test]
    fn gemm_crate_ignores_an_unread_destination() {
        let (m, k, n) = (33, 17, 65);
        let a: Vec<f32> = (0..m * k).map(|i| (i % 7) as f32 - 3.0).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i % 5) as f32 - 2.0).collect();
        let mut out = vec![f32::NAN; m * n];
        // SAFETY: row-major buffers of exactly m x k, k x n and m x n elements.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                out.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                b.as_ptr(),
                1,
                n as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
        for i in 0..m {
            for j in 0..n {
                let want: f32 = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
                assert_eq!(out[i * n + j], want, "({i}, {j})");
            }
        }
    }
}
