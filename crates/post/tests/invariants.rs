//! Post-processing types keep their invariants when deserialised, and window sizes that would
//! ask for gigabytes are refused.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;

use hms_post::{SavitzkyGolay, VarianceRescaler, MAX_SAVGOL_WINDOW};

#[test]
fn variance_rescaler_is_validated_when_deserialised() {
    let r = VarianceRescaler::from_std(ndarray::array![1.0, 2.0]).unwrap();
    let json = serde_json::to_string(&r).unwrap();
    assert_eq!(serde_json::from_str::<VarianceRescaler>(&json).unwrap(), r);
    for bad in [
        json.replace("2.0", "0.0"),
        json.replace("2.0", "-2.0"),
        r#"{"train_std": {"v": 1, "dim": [0], "data": []}}"#.to_string(),
    ] {
        assert!(
            serde_json::from_str::<VarianceRescaler>(&bad).is_err(),
            "{bad}"
        );
    }
    assert!(VarianceRescaler::fit(ndarray::Array2::<f64>::zeros((5, 0)).view()).is_err());
}

#[test]
fn savitzky_golay_windows_are_bounded() {
    assert!(SavitzkyGolay::new(MAX_SAVGOL_WINDOW, 3).is_ok());
    let e = SavitzkyGolay::new(1_000_000_001, 3).unwrap_err();
    assert!(e.to_string().contains("1..=1001"), "{e}");
}
