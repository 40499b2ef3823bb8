//! Model files under hostile input: mutated valid files (truncations, bit flips, header and
//! length fields replaced by extreme values) must give an error or a consistent model, never a
//! panic, with memory bounded; a model whose normalisers do not fit the network fails at
//! load, naming the file and the field.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_nets::{ModelFile, NetConfig, Network};
use hms_track::Normaliser;
use ndarray::Array2;
use proptest::prelude::*;
use std::path::Path;

/// This test binary's allocator: single allocations above `LIMIT` are refused (the process then
/// aborts, failing the run); it records the largest request and each thread's peak.
#[global_allocator]
static ALLOC: hms_testkit::CappedAllocator = hms_testkit::CappedAllocator::new(LIMIT);

/// The largest single allocation this test binary allows.
const LIMIT: usize = 64 << 20;

fn norm(cols: usize, prefix: &str) -> Normaliser {
    let x = Array2::from_shape_fn((20, cols), |(t, j)| ((t * 3 + j * 7) % 11) as f64);
    let names = (0..cols).map(|j| format!("{prefix}{j}")).collect();
    Normaliser::fit_matrices(&[x.view()], names).unwrap()
}

/// A small valid DNN-BLSTM model file with both normalisers.
fn valid_bytes() -> Vec<u8> {
    let cfg = NetConfig::dnn_blstm(4, &[5], 3, 2).unwrap();
    let net = Network::<f32>::new(&cfg, 2).unwrap();
    let mut m = ModelFile::new(&net, Some(norm(4, "in")), Some(norm(2, "out")));
    m.meta.insert("system".into(), "dnn-blstm".into());
    m.to_bytes().unwrap()
}

/// Loading must give an error naming the file, or a model that is consistent.
fn load_is_sound(bytes: &[u8]) {
    let path = Path::new("mutated.hmsnet");
    match ModelFile::from_bytes(bytes, path) {
        Ok(m) => {
            m.check().unwrap();
            let net = m.network().unwrap();
            let x = Array2::<f32>::zeros((6, net.config().input()));
            hms_nets::predict(&net, x.view()).unwrap();
        }
        Err(e) => assert!(e.to_string().contains("mutated.hmsnet"), "{e}"),
    }
    assert!(hms_testkit::largest() <= LIMIT);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn truncated_files_fail_cleanly(frac in 0.0f64..1.0) {
        let bytes = valid_bytes();
        let n = ((bytes.len() as f64) * frac) as usize;
        load_is_sound(&bytes[..n.min(bytes.len() - 1)]);
    }

    #[test]
    fn bit_flips_fail_cleanly_or_load_consistently(flips in prop::collection::vec((any::<prop::sample::Index>(), 0u8..8), 1..6)) {
        let mut bytes = valid_bytes();
        for (at, bit) in flips {
            let i = at.index(bytes.len());
            bytes[i] ^= 1 << bit;
        }
        load_is_sound(&bytes);
    }

    #[test]
    fn extreme_header_and_length_fields_fail_cleanly(
        at in any::<prop::sample::Index>(),
        value in prop_oneof![Just(u64::MAX), Just(u64::MAX / 2), Just(1u64 << 40), Just(1u64 << 32), Just(0u64), Just(0x7FF0_0000_0000_0000u64)],
        width in prop_oneof![Just(4usize), Just(8usize)],
    ) {
        let mut bytes = valid_bytes();
        let i = at.index(bytes.len() - width);
        bytes[i..i + width].copy_from_slice(&value.to_le_bytes()[..width]);
        load_is_sound(&bytes);
    }
}

#[test]
fn every_eight_byte_field_replaced_by_huge_lengths() {
    // Exhaustively: each 8-byte window (bincode's lengths are u64) set to 2^62.
    let bytes = valid_bytes();
    for i in 12..bytes.len() - 8 {
        let mut b = bytes.clone();
        b[i..i + 8].copy_from_slice(&(1u64 << 62).to_le_bytes());
        load_is_sound(&b);
    }
}

#[test]
fn normalisers_that_do_not_fit_the_network_fail_at_load_naming_the_field() {
    let cfg = NetConfig::dnn(4, &[5], 2).unwrap();
    let net = Network::<f32>::new(&cfg, 1).unwrap();
    // Built in memory: writing refuses it.
    let bad = ModelFile::new(&net, Some(norm(3, "in")), Some(norm(2, "out")));
    let e = bad.to_bytes().unwrap_err().to_string();
    assert!(
        e.contains("input_norm") && e.contains('3') && e.contains('4'),
        "{e}"
    );
    // Stacked inputs: 8 inputs are 2 frames of a 4-column normaliser, and that is fine.
    let stacked = NetConfig::dnn(8, &[5], 2).unwrap();
    let ok = ModelFile::new(
        &Network::<f32>::new(&stacked, 1).unwrap(),
        Some(norm(4, "in")),
        Some(norm(2, "out")),
    );
    ok.check().unwrap();
    let bad = ModelFile::new(&net, Some(norm(4, "in")), Some(norm(9, "out")));
    let e = bad.check().unwrap_err().to_string();
    assert!(e.contains("output_norm") && e.contains('9'), "{e}");
    // A file whose stored normaliser was swapped for a wider one (as another build or a
    // corrupted copy might hold): the encoding is the same apart from the normaliser, so
    // splice one model's normaliser bytes into the other's file.
    let good = ModelFile::new(&net, Some(norm(4, "in")), None);
    let wide = NetConfig::dnn(6, &[5], 2).unwrap();
    let other = ModelFile::new(
        &Network::<f32>::new(&wide, 1).unwrap(),
        Some(norm(6, "in")),
        None,
    );
    let a = good.to_bytes().unwrap();
    let b = other.to_bytes().unwrap();
    // The normaliser follows the tensors: find where `good`'s normaliser starts by encoding
    // a model without one and comparing lengths.
    let none = ModelFile::new(&net, None, None).to_bytes().unwrap();
    let none_b = ModelFile::new(&Network::<f32>::new(&wide, 1).unwrap(), None, None)
        .to_bytes()
        .unwrap();
    // `to_bytes` of a model without normalisers ends in [input None, output None, meta len];
    // the normaliser of `a` is the bytes between `none`'s prefix and its tail.
    let tail = 1 + 8; // output_norm None tag, empty meta length
    let start_a = none.len() - tail - 1;
    let start_b = none_b.len() - tail - 1;
    let mut spliced = a[..start_a].to_vec();
    spliced.extend_from_slice(&b[start_b..b.len() - tail]);
    spliced.extend_from_slice(&a[a.len() - tail..]);
    let e = ModelFile::from_bytes(&spliced, Path::new("spliced.hmsnet"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("spliced.hmsnet") && e.contains("input_norm") && e.contains('6'),
        "{e}"
    );
    // Trailing bytes after a valid payload are refused too.
    let mut longer = a.clone();
    longer.push(0);
    assert!(ModelFile::from_bytes(&longer, Path::new("x")).is_err());
    assert!(ModelFile::from_bytes(&a, Path::new("x")).is_ok());
}
