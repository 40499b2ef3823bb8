//! The BLAS thread count, in a test binary of its own: it changes a process-wide setting, so
//! it must not run beside the tests that do BLAS work.
#![allow(clippy::unwrap_used)]

use std::sync::Mutex;

/// The two tests change the one process-wide count: they take turns.
static SERIAL: Mutex<()> = Mutex::new(());

#[test]
fn thread_count_round_trips_and_stays_within_the_pool() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let pool = hms_blas::pool_size();
    let before = hms_blas::num_threads();
    assert!(pool >= 1 && (1..=pool).contains(&before));
    assert_eq!(hms_blas::set_num_threads(1), 1);
    assert_eq!(hms_blas::num_threads(), 1);
    // Never above the pool OpenBLAS started with, never below 1.
    assert_eq!(hms_blas::set_num_threads(pool + 7), pool);
    assert_eq!(hms_blas::num_threads(), pool);
    assert_eq!(hms_blas::set_num_threads(0), 1);
    assert_eq!(hms_blas::set_num_threads(before), before);
    assert_eq!(hms_blas::num_threads(), before);
}

#[test]
fn setting_the_count_while_other_threads_run_blas_is_safe() {
    use ndarray::Array2;
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Large enough for OpenBLAS to split each product over its pool (ndarray's `blas`
    // feature sends `dot` to `cblas_dgemm`).
    let a = Array2::<f64>::from_shape_fn((160, 160), |(i, j)| ((i * 7 + j) % 13) as f64 * 0.1);
    let want = a.dot(&a);
    let pool = hms_blas::pool_size();
    std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|_| {
                s.spawn(|| {
                    for _ in 0..100 {
                        let got = a.dot(&a);
                        assert!((&got - &want).iter().all(|d| d.abs() < 1e-9));
                    }
                })
            })
            .collect();
        for k in 0..400 {
            hms_blas::set_num_threads(1 + k % pool);
        }
        for w in workers {
            w.join().unwrap();
        }
    });
    hms_blas::set_num_threads(pool);
}
