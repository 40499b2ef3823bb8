//! Property tests of the id rule: whatever the id, `id_path` gives a file directly inside the
//! folder or an error; never a path that leaves it.

use hms_track::{check_id, id_path, MAX_ID_LEN};
use proptest::prelude::*;
use std::path::{Component, Path};

/// Ids a hostile manifest could hold: separators, dots, unicode, empty and very long ones.
fn hostile_id() -> impl Strategy<Value = String> {
    prop_oneof![
        "[a-zA-Z0-9_.-]{0,20}",
        "(\\.\\./)*[a-z]{0,5}(/[a-z]{0,5}){0,3}",
        "/[a-z/]{0,12}",
        "\\PC{0,12}",
        "[a-z]{120,140}",
        Just("a".repeat(10_000)),
        Just(String::new()),
        Just("..".into()),
        Just(".".into()),
        Just("C:\\x".into()),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn id_paths_never_leave_their_folder(id in hostile_id()) {
        let dir = Path::new("out");
        match id_path(dir, "speaker-", &id, ".npy") {
            Ok(p) => {
                prop_assert_eq!(p.parent(), Some(dir));
                prop_assert!(p.components().all(|c| matches!(c, Component::Normal(_))));
                prop_assert!(id.chars().count() <= MAX_ID_LEN && !id.starts_with('.'));
            }
            Err(_) => prop_assert!(check_id(&id).is_err()),
        }
    }
}
