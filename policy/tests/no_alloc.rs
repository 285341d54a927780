//! The candidate methods must not allocate once their `Scratch` has grown to the query's size.
//! This test binary counts every allocation made through the global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use selftransfer_policy::intersection::{Method, Params, Scratch, SquashedGaussian, intersect};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn intersection_queries_do_not_allocate_after_warm_up() {
    let d = 8;
    let lm: Vec<f32> = (0..d).map(|k| 0.1 * k as f32).collect();
    let am: Vec<f32> = (0..d).map(|k| 0.1 * k as f32 + 0.3).collect();
    let (ls, als) = (vec![-0.5f32; d], vec![-0.7f32; d]);
    let learner = SquashedGaussian {
        mean: &lm,
        log_std: &ls,
    };
    let advisor = SquashedGaussian {
        mean: &am,
        log_std: &als,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut out = vec![0.0f32; d];
    for method in Method::ALL {
        let params = Params {
            method,
            candidates: 4096,
            psi: 0.5,
        };
        let mut scratch = Scratch::default();
        // Warm-up: the scratch grows, and the kernel's CPU-feature detection runs once.
        for _ in 0..3 {
            intersect(&params, learner, advisor, &mut rng, &mut scratch, &mut out);
        }
        let before = ALLOCS.load(Ordering::Relaxed);
        for _ in 0..50 {
            intersect(&params, learner, advisor, &mut rng, &mut scratch, &mut out);
        }
        let after = ALLOCS.load(Ordering::Relaxed);
        assert_eq!(
            after - before,
            0,
            "{method:?} allocated {} times",
            after - before
        );
    }
}
