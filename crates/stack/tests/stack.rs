//! Tests of context stacking and windowing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_stack::{
    stack_context, stack_context_beside, stack_matrix, windows, Remainder, StackError,
};
use hms_track::Track;
use ndarray::Array2;
use proptest::prelude::*;

fn track(t: usize, d: usize) -> Track {
    let data = Array2::from_shape_fn((t, d), |(i, j)| (i * 100 + j) as f64);
    let names = (0..d).map(|j| format!("f{j}")).collect();
    Track::new(data, 100.0, names).unwrap()
}

proptest! {
    #[test]
    fn centre_block_gives_the_input_back(t in 1usize..40, d in 1usize..6, before in 0usize..6, after in 0usize..6) {
        let x = track(t, d);
        let s = stack_context(&x, before, after).unwrap();
        prop_assert_eq!(s.n_dims(), d * (before + after + 1));
        let centre: Vec<usize> = (before * d..(before + 1) * d).collect();
        let back = s.select_indices(&centre).unwrap();
        prop_assert_eq!(back.data(), x.data());
        // Offset blocks hold shifted, edge-clamped copies.
        for k in 0..before + after + 1 {
            for i in 0..t {
                let src = (i as i64 + k as i64 - before as i64).clamp(0, t as i64 - 1) as usize;
                for j in 0..d {
                    prop_assert_eq!(s.data()[[i, k * d + j]], x.data()[[src, j]]);
                }
            }
        }
    }

    #[test]
    fn windows_cover_every_frame_once_or_overlap(n in 1usize..2000, w in 1usize..400) {
        let ws = windows(n, w, Remainder::ShiftBack).unwrap();
        let mut covered = vec![false; n];
        for r in &ws {
            prop_assert!(r.end <= n);
            prop_assert!(r.len() == w.min(n));
            for t in r.clone() { covered[t] = true; }
        }
        prop_assert!(covered.iter().all(|&c| c));
        let short = windows(n, w, Remainder::Short).unwrap();
        prop_assert_eq!(short.iter().map(|r| r.len()).sum::<usize>(), n);
        match windows(n, w, Remainder::Drop) {
            Ok(d) => prop_assert!(d.iter().all(|r| r.len() == w)),
            Err(_) => prop_assert!(n < w),
        }
    }
}

#[test]
fn paper_dimensions() {
    // dnn: 52 speech columns over 11 frames = 572; bottleneck: 16 over 41 = 656; 52 + 656 = 708.
    let speech = track(50, 52);
    assert_eq!(stack_context(&speech, 5, 5).unwrap().n_dims(), 572);
    let bn = Track::new(
        Array2::zeros((50, 16)),
        100.0,
        (0..16).map(|j| format!("bn{j}")).collect::<Vec<_>>(),
    )
    .unwrap();
    let bn_stacked = stack_context(&bn, 20, 20).unwrap();
    assert_eq!(bn_stacked.n_dims(), 656);
    let joined = Track::concat(&[&speech, &bn_stacked]).unwrap();
    assert_eq!(joined.n_dims(), 708);
    assert_eq!(joined.names()[52], "bn0@-20");
    assert_eq!(joined.names()[52 + 20 * 16 + 3], "bn3@0");
    assert_eq!(joined.names()[707], "bn15@+20");
}

#[test]
fn names_and_errors() {
    let x = Track::new(Array2::zeros((4, 1)), 100.0, vec!["mcep3"]).unwrap();
    let s = stack_context(&x, 2, 2).unwrap();
    assert_eq!(
        s.names(),
        ["mcep3@-2", "mcep3@-1", "mcep3@0", "mcep3@+1", "mcep3@+2"]
    );
    assert!(matches!(
        stack_matrix(Array2::<f64>::zeros((0, 3)).view(), 1, 1),
        Err(StackError::Empty { .. })
    ));
    assert!(windows(10, 0, Remainder::Drop).is_err());
    assert!(windows(0, 10, Remainder::Drop).is_err());
    assert_eq!(windows(10, 300, Remainder::ShiftBack).unwrap(), vec![0..10]);
    assert_eq!(
        windows(700, 300, Remainder::Short).unwrap(),
        vec![0..300, 300..600, 600..700]
    );
    assert_eq!(
        windows(700, 300, Remainder::Drop).unwrap(),
        vec![0..300, 300..600]
    );
}

#[test]
fn contexts_that_ask_for_gigabytes_are_refused() {
    let x = Array2::<f64>::zeros((100, 52));
    let e = stack_matrix(x.view(), 1_000_000_000, 5).unwrap_err();
    assert!(e.to_string().contains("at most 1000"), "{e}");
    assert!(stack_matrix(x.view(), usize::MAX, usize::MAX).is_err());
    let s = stack_matrix(x.view(), hms_stack::MAX_CONTEXT, 0).unwrap();
    assert_eq!(s.ncols(), 52 * 1001);
}

#[test]
fn stacking_beside_a_prefix_equals_concatenating_the_stack() {
    let (speech, bn) = (track(57, 5), track(57, 3));
    for (before, after) in [(0, 0), (2, 2), (20, 20), (60, 1)] {
        let joined = stack_context_beside(&speech, &bn, before, after).unwrap();
        let z = stack_context(&bn, before, after).unwrap();
        let expected = Track::concat(&[&speech, &z]).unwrap();
        assert_eq!(joined, expected);
    }
    // Other grids and empty tracks are named errors.
    let e = stack_context_beside(&track(56, 5), &bn, 1, 1).unwrap_err();
    assert!(e.to_string().contains("56 frames"), "{e}");
    assert!(stack_context_beside(&speech, &bn, 1001, 0).is_err());
}

#[test]
fn strided_taps_reach_further_with_the_same_columns() {
    let (speech, bn) = (track(57, 5), track(57, 3));
    // Step 1 is the contiguous stacking.
    assert_eq!(
        hms_stack::stack_context_beside_strided(&speech, &bn, 4, 4, 1).unwrap(),
        stack_context_beside(&speech, &bn, 4, 4).unwrap()
    );
    for (before, after, step) in [(2, 2, 5), (3, 1, 4), (20, 20, 5), (0, 2, 7)] {
        let s = hms_stack::stack_context_beside_strided(&speech, &bn, before, after, step).unwrap();
        assert_eq!(s.n_dims(), 5 + 3 * (before + after + 1));
        // Tap k holds frame t + (k - before) * step, clamped to the ends; named in frames.
        for k in 0..before + after + 1 {
            let off = (k as i64 - before as i64) * step as i64;
            assert_eq!(s.names()[5 + 3 * k + 1], hms_stack::context_name("f1", off));
            for t in 0..57 {
                let src = (t as i64 + off).clamp(0, 56) as usize;
                for j in 0..3 {
                    assert_eq!(s.data()[[t, 5 + 3 * k + j]], bn.data()[[src, j]]);
                }
            }
        }
        // The block form gives the same rows.
        let block = hms_stack::stack_beside_block_strided(
            speech.view(),
            bn.view(),
            before,
            after,
            step,
            10..30,
        )
        .unwrap();
        assert_eq!(block, s.data().slice(ndarray::s![10..30, ..]));
    }
    assert_eq!(
        hms_stack::stack_context_beside_strided(&speech, &bn, 2, 2, 5)
            .unwrap()
            .names()[5],
        "f0@-10"
    );
    // A step of 0 and a reach beyond MAX_CONTEXT frames are named errors.
    let e = hms_stack::stack_context_beside_strided(&speech, &bn, 2, 2, 0).unwrap_err();
    assert!(e.to_string().contains("step of 0"), "{e}");
    let e = hms_stack::stack_context_beside_strided(&speech, &bn, 201, 0, 5).unwrap_err();
    assert!(e.to_string().contains("at most 1000 frames"), "{e}");
    assert!(hms_stack::stack_context_beside_strided(&speech, &bn, 200, 200, 5).is_ok());
    assert!(
        hms_stack::stack_context_beside_strided(&speech, &bn, usize::MAX, 0, usize::MAX).is_err()
    );
}
