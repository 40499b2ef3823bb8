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
//!
//! There is no build of OpenBLAS from source: `openblas-src`'s `static` feature downloads
//! OpenBLAS's release at build time, which offline machines (and CI here) cannot do.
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
///
/// # The precondition, enforced
/// OpenBLAS (pthreads build) starts a pool of worker threads when it is loaded, sized by
/// `OPENBLAS_NUM_THREADS` or the CPU count. `openblas_set_num_threads(n)` with `n` above that
/// pool creates threads and resizes OpenBLAS's thread tables, which is unsafe while another
/// thread is inside a BLAS call; with `n` within the pool it only stores the count that each
/// later BLAS call reads when it starts. [`set_num_threads`] therefore never goes above the
/// pool OpenBLAS started with, and serialises its callers with a process-wide lock: a BLAS
/// call already running keeps the thread count it started with, calls that start later see
/// the new one. That makes it safe to call at any time.
#[allow(unsafe_code)]
mod threads {
    use std::os::raw::c_int;
    use std::sync::{Mutex, OnceLock};

    extern "C" {
        fn openblas_set_num_threads(n: c_int);
        fn openblas_get_num_threads() -> c_int;
    }

    /// Serialises every change of the thread count.
    static LOCK: Mutex<()> = Mutex::new(());

    /// The pool OpenBLAS started with, read before this crate first changes the count.
    static POOL: OnceLock<usize> = OnceLock::new();

    fn current() -> usize {
        // SAFETY: a documented OpenBLAS entry point (openblas_config.h) that only reads
        // OpenBLAS's thread count, present in every OpenBLAS build this crate links.
        let n = unsafe { openblas_get_num_threads() };
        usize::try_from(n).unwrap_or(1).max(1)
    }

    /// The number of threads in OpenBLAS's pool: the most [`set_num_threads`] will set.
    pub fn pool_size() -> usize {
        *POOL.get_or_init(current)
    }

    /// Sets the number of threads OpenBLAS uses for each call that starts from now on,
    /// clamped to `1..=`[`pool_size`]; returns the number set. Safe to call at any time (see
    /// the module docs): calls already running are not affected.
    pub fn set_num_threads(n: usize) -> usize {
        let _serial = LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let n = n.clamp(1, pool_size());
        let c = c_int::try_from(n).unwrap_or(1);
        // SAFETY: `c` lies within the pool OpenBLAS created at load, so OpenBLAS creates no
        // threads and resizes no tables; it stores the count later calls read. The lock above
        // keeps two setters from interleaving.
        unsafe { openblas_set_num_threads(c) }
        n
    }

    /// The number of threads OpenBLAS uses for each call.
    pub fn num_threads() -> usize {
        current()
    }
}
pub use threads::{num_threads, pool_size, set_num_threads};

/// The CPU kernel set the linked OpenBLAS chose for this machine at load time (e.g.
/// `Zen`, `Haswell`, `SkylakeX`), for logs and reports: a distribution's OpenBLAS picks it
/// from the CPU it finds (or from `OPENBLAS_CORETYPE`), and results computed with different
/// kernel sets can differ in their last bits.
#[allow(unsafe_code)]
pub fn core_name() -> String {
    use std::ffi::CStr;
    use std::os::raw::c_char;
    extern "C" {
        fn openblas_get_corename() -> *mut c_char;
    }
    // SAFETY: a documented OpenBLAS entry point (openblas_config.h) that returns a pointer
    // to a static NUL-terminated name (never freed, never written after load); a null
    // pointer is checked.
    let p = unsafe { openblas_get_corename() };
    if p.is_null() {
        return "unknown".into();
    }
    // SAFETY: `p` is non-null and points at OpenBLAS's static NUL-terminated string.
    unsafe { CStr::from_ptr(p) }
        .to_string_lossy()
        .trim()
        .to_string()
}

/// Does nothing; calling it makes the dependency on the linked backend explicit.
#[inline]
pub fn ensure_linked() {}

/// The backend this crate was built with, for logs and benchmark reports.
pub fn backend_name() -> &'static str {
    "openblas-system"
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
    fn openblas_names_the_kernel_set_it_chose() {
        let name = super::core_name();
        assert!(
            !name.is_empty() && name.chars().all(|c| c.is_ascii_graphic()),
            "{name:?}"
        );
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
