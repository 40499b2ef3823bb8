//! Links the BLAS/LAPACK backend that `ndarray-linalg` (and ndarray's `blas` feature) call into.
//!
//! hmsynth's library crates depend on `ndarray-linalg` without choosing a backend, so that a
//! program reusing them can pick its own. Binaries, benchmarks and the libraries' own tests pick
//! one by depending on this crate and naming it once:
//!
//! ```
//! use hms_blas as _; // links OpenBLAS into this binary or test
//! ```
//!
//! # Features
//! - `openblas-system` (default): the distribution's OpenBLAS (`libopenblas-dev` on Debian).
//!   The build script stops with the install command when the library is missing, instead of
//!   a linker error.
//! - `openblas-static`: OpenBLAS compiled from source by `openblas-src`; needs network access
//!   at build time.
//!
//! # Why a crate
//! A test or binary that uses BLAS through ndarray but never names `ndarray_linalg` fails to
//! link with undefined `cblas_*` symbols: the crate that carries the link directive is dropped
//! as unused. Naming `hms_blas` keeps it, and [`ensure_linked`] gives code a way to say so.
//!
//! The `OPENBLAS_CORETYPE` environment variable can speed up the system OpenBLAS on some CPUs
//! (e.g. `Zen` on AMD Zen 4); it is documented for users in the README, and never set by code.

extern crate openblas_src as _;
pub use ndarray_linalg;

/// OpenBLAS's thread count, as a program (never a library) may set it.
#[allow(unsafe_code)]
mod threads {
    use std::os::raw::c_int;

    extern "C" {
        fn openblas_set_num_threads(n: c_int);
        fn openblas_get_num_threads() -> c_int;
    }

    /// Sets the number of threads OpenBLAS uses for each call (at least 1). Call it before
    /// any BLAS work starts, and never while another thread is inside a BLAS call.
    pub fn set_num_threads(n: usize) {
        let n = c_int::try_from(n.max(1)).unwrap_or(c_int::MAX);
        // SAFETY: a documented OpenBLAS entry point (openblas_config.h) taking a plain int,
        // present in every OpenBLAS build this crate links (system or static).
        unsafe { openblas_set_num_threads(n) }
    }

    /// The number of threads OpenBLAS uses for each call.
    pub fn num_threads() -> usize {
        // SAFETY: as above; it only reads OpenBLAS's thread count.
        let n = unsafe { openblas_get_num_threads() };
        usize::try_from(n).unwrap_or(1).max(1)
    }
}
pub use threads::{num_threads, set_num_threads};

/// Does nothing; calling it makes the dependency on the linked backend explicit.
#[inline]
pub fn ensure_linked() {}

/// The backend this crate was built with, for logs and benchmark reports.
pub fn backend_name() -> &'static str {
    if cfg!(feature = "openblas-system") {
        "openblas-system"
    } else {
        "openblas-static"
    }
}

#[cfg(test)]
mod tests {
    use ndarray::array;
    use ndarray_linalg::Solve;

    #[test]
    fn lapack_solves_a_small_system() {
        let a = array![[3.0_f64, 1.0], [1.0, 2.0]];
        let b = array![9.0_f64, 8.0];
        let x = a.solve_into(b).expect("LAPACK solve");
        assert!((x[0] - 2.0).abs() < 1e-12 && (x[1] - 3.0).abs() < 1e-12);
    }

    #[test]
    fn thread_count_round_trips() {
        let before = super::num_threads();
        assert!(before >= 1);
        super::set_num_threads(1);
        assert_eq!(super::num_threads(), 1);
        super::set_num_threads(before);
        assert_eq!(super::num_threads(), before);
    }

    #[test]
    fn blas_gemm_through_ndarray() {
        let a = ndarray::Array2::<f32>::from_shape_fn((64, 32), |(i, j)| (i + j) as f32 * 0.01);
        let b = ndarray::Array2::<f32>::from_shape_fn((32, 16), |(i, j)| (i * j) as f32 * 0.01);
        let c = a.dot(&b);
        let mut naive = 0.0_f32;
        for k in 0..32 {
            naive += a[[5, k]] * b[[k, 7]];
        }
        assert!((c[[5, 7]] - naive).abs() < 1e-4);
    }
}
