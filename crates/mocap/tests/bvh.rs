//! Head motion from full-body BVH skeletons (issue 15): every channel order, with and without
//! position channels, common frame rates, offsets in cm or m, torso-relative motion, other
//! forward axes, the round trip through the head BVH that `head-motion --bvh` writes, and the
//! bad input the issue lists.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_mocap::rotation::{
    angle_between, euler_angles, from_euler, from_pitch_yaw_roll, from_zxy, mul, transpose, Mat3,
    IDENTITY,
};
use hms_mocap::{
    head_rotation, parse_bvh, read_bvh, read_head, write_bvh, Bvh, BvhChannel, BvhForward,
    BvhHeadConfig, BvhJoint, HeadConfig, HeadSpec, MarkerSet, MocapError, UpAxis,
};
use ndarray::Array3;
use std::f64::consts::TAU;
use std::path::{Path, PathBuf};

/// The head frame (X forward, Y left, Z up) in BVH world axes (Z forward, X left, Y up).
const M: Mat3 = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];

/// The generator's head angles in degrees at time `t` seconds (all 0 at t = 0).
fn truth(t: f64) -> [f64; 3] {
    [
        15.0 * (TAU * 0.4 * t).sin() + 4.0 * (TAU * 1.3 * t).sin(),
        30.0 * (TAU * 0.25 * t).sin(),
        -8.0 * (TAU * 0.6 * t).sin(),
    ]
}

fn world_head(t: f64) -> Mat3 {
    let [p, y, r] = truth(t).map(f64::to_radians);
    mul(&mul(&M, &from_pitch_yaw_roll(p, y, r)), &transpose(&M))
}

fn rot_channels(order: [usize; 3]) -> Vec<BvhChannel> {
    order
        .iter()
        .map(|a| {
            [
                BvhChannel::Xrotation,
                BvhChannel::Yrotation,
                BvhChannel::Zrotation,
            ][*a]
        })
        .collect()
}

const ORDERS: [[usize; 3]; 6] = [
    [0, 1, 2],
    [0, 2, 1],
    [1, 0, 2],
    [1, 2, 0],
    [2, 0, 1],
    [2, 1, 0],
];

struct Body {
    orders: [[usize; 3]; 4],
    positions: bool,
    rate: f64,
    /// File units per metre (100 = cm).
    units: f64,
    /// Rotation of the body about Y (sway) on the root.
    sway: bool,
    /// The head joint's local axes relative to the world at rest (for other forward axes).
    head_rest: Mat3,
    seconds: f64,
}

impl Default for Body {
    fn default() -> Self {
        Self {
            orders: [[2, 0, 1]; 4],
            positions: true,
            rate: 100.0,
            units: 100.0,
            sway: true,
            head_rest: IDENTITY,
            seconds: 4.0,
        }
    }
}

/// A root-spine-neck-head skeleton whose head joint's global orientation is
/// `world_head(t) * head_rest`, the body swaying on the root.
fn body(b: &Body) -> Bvh {
    let names = ["Hips", "Spine", "Neck", "Head"];
    let offsets = [
        [0.0, 1.0, 0.0],
        [0.0, 0.1, 0.0],
        [0.0, 0.45, 0.02],
        [0.0, 0.1, 0.0],
    ];
    let joints: Vec<BvhJoint> = (0..4)
        .map(|j| {
            let mut ch = Vec::new();
            if b.positions && j == 0 {
                ch.extend([
                    BvhChannel::Xposition,
                    BvhChannel::Yposition,
                    BvhChannel::Zposition,
                ]);
            }
            ch.extend(rot_channels(b.orders[j]));
            BvhJoint {
                name: names[j].into(),
                parent: (j > 0).then(|| j - 1),
                offset: offsets[j].map(|v| v * b.units),
                channels: Some(ch),
                first_column: 0,
                line: 0,
            }
        })
        .collect();
    let n = (b.seconds * b.rate) as usize + 1;
    let mut rots = vec![Vec::new(); 4];
    let mut trans = vec![Vec::new(); 4];
    for k in 0..n {
        let t = k as f64 / b.rate;
        let s = if b.sway { 1.0 } else { 0.0 };
        let root = from_euler(
            [1, 0, 2],
            [
                s * (20.0 * (TAU * 0.1 * t).sin()).to_radians(),
                s * (5.0 * (TAU * 0.17 * t).sin()).to_radians(),
                s * (3.0 * (TAU * 0.23 * t).sin()).to_radians(),
            ],
        );
        let spine = from_euler(
            [0, 1, 2],
            [(10.0 * (TAU * 0.3 * t).sin()).to_radians(), 0.1, 0.0],
        );
        let neck = from_euler(
            [2, 0, 1],
            [
                (4.0 * (TAU * 0.2 * t).sin()).to_radians(),
                (7.0 * (TAU * 0.5 * t).sin()).to_radians(),
                -0.1,
            ],
        );
        let parent = mul(&mul(&root, &spine), &neck);
        let head = mul(&transpose(&parent), &mul(&world_head(t), &b.head_rest));
        for (j, r) in [root, spine, neck, head].into_iter().enumerate() {
            rots[j].push(r);
            trans[j].push([0.0; 3]);
        }
        trans[0][k] = [
            0.3 * b.units * (TAU * 0.05 * t).sin(),
            0.95 * b.units,
            0.1 * b.units * t,
        ];
    }
    Bvh::from_local_poses(Path::new("body.bvh"), joints, 1.0 / b.rate, &rots, &trans).unwrap()
}

/// Writes `bvh` with 6 decimals and a frame time written as corpora do (`%.6f`), reads it back.
fn round_trip(bvh: &Bvh, name: &str) -> (Bvh, PathBuf) {
    let mut text = bvh.to_text(6).unwrap();
    let ft = format!("Frame Time: {}", bvh.frame_time);
    text = text.replace(&ft, &format!("Frame Time: {:.6}", bvh.frame_time));
    let path = std::env::temp_dir().join(format!("hms-bvh-{}-{name}.bvh", std::process::id()));
    std::fs::write(&path, text).unwrap();
    (read_bvh(&path).unwrap(), path)
}

fn worst_vs_truth(track: &hms_track::Track) -> f64 {
    let mut worst = 0.0_f64;
    for k in 0..track.n_frames() {
        let want = truth(track.time_of(k));
        for a in 0..3 {
            worst = worst.max((track.data()[[k, a]] - want[a]).abs());
        }
    }
    worst
}

#[test]
fn euler_decomposition_recomposes_in_every_order() {
    for order in ORDERS {
        for k in 0..200 {
            let a = [0.7 * k as f64, -1.3 * k as f64, 0.37 * k as f64 + 0.2].map(|v| v.sin() * 3.0);
            let r = from_euler(order, a);
            let e = euler_angles(order, &r);
            assert!(
                angle_between(&from_euler(order, e), &r) < 1e-12,
                "{order:?} {a:?}"
            );
        }
        // Gimbal lock: the middle angle at +-90 degrees.
        for sgn in [1.0, -1.0] {
            let r = from_euler(order, [0.4, sgn * std::f64::consts::FRAC_PI_2, -0.3]);
            let e = euler_angles(order, &r);
            assert!(
                angle_between(&from_euler(order, e), &r) < 1e-7,
                "{order:?} lock"
            );
        }
    }
    // ZXY is the order of the head BVH (checked against scipy in reference.rs).
    let r = from_zxy(0.3, -0.2, 1.1);
    assert!(angle_between(&from_euler([2, 0, 1], [0.3, -0.2, 1.1]), &r) < 1e-15);
}

#[test]
fn local_rotations_apply_channels_leftmost_outermost() {
    let text = "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\nEnd Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 1\nFrame Time: 0.01\n5 6 7 30 -20 45\n";
    let b = parse_bvh(text, Path::new("a.bvh")).unwrap();
    let want = from_euler(
        [1, 0, 2],
        [
            30f64.to_radians(),
            (-20f64).to_radians(),
            45f64.to_radians(),
        ],
    );
    assert!(angle_between(&b.local_rotation(0, 0), &want) < 1e-15);
    // Spelled out: Ry(30) Rx(-20) Rz(45).
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let ry = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]];
    let (c, s) = ((-20f64).to_radians().cos(), (-20f64).to_radians().sin());
    let rx = [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]];
    let (c, s) = (45f64.to_radians().cos(), 45f64.to_radians().sin());
    let rz = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    assert!(angle_between(&mul(&mul(&ry, &rx), &rz), &want) < 1e-15);
}

#[test]
fn every_channel_order_with_and_without_positions() {
    for (i, order) in ORDERS.into_iter().enumerate() {
        for positions in [true, false] {
            // Mixed orders along the chain too: the head's order differs from its parents'.
            let orders = [order, ORDERS[(i + 1) % 6], ORDERS[(i + 2) % 6], order];
            let b = Body {
                orders,
                positions,
                seconds: 2.0,
                ..Body::default()
            };
            let (bvh, path) = round_trip(&body(&b), &format!("order{i}{positions}"));
            let h = bvh.head_rotation(&BvhHeadConfig::new("Head")).unwrap();
            let tr = h.head_track(100.0).unwrap();
            let w = worst_vs_truth(&tr);
            assert!(w < 2e-5, "{order:?} positions {positions}: {w} deg");
            std::fs::remove_file(path).unwrap();
        }
    }
}

#[test]
fn frame_rates_and_units() {
    for (rate, units) in [(30.0, 100.0), (60.0, 1.0), (120.0, 100.0), (90.0, 2.54)] {
        let b = Body {
            rate,
            units,
            ..Body::default()
        };
        let (bvh, path) = round_trip(&body(&b), &format!("rate{rate}"));
        // %.6f frame times read back as the whole rate they round.
        assert_eq!(bvh.rate, rate);
        let h = bvh.head_rotation(&BvhHeadConfig::new("Head")).unwrap();
        // At the file's own rate the frames are kept as they are.
        let native = h.head_track(rate).unwrap();
        assert_eq!(native.n_frames(), bvh.n_frames());
        assert!(worst_vs_truth(&native) < 2e-5, "{rate} Hz native");
        // On the 100 Hz grid, SLERP between frames: the error is the interpolation's, at most
        // h^2 / 8 times the angular acceleration (|f''| <= 15 (2 pi 0.4)^2 + 4 (2 pi 1.3)^2
        // = 362 deg/s^2 on pitch), plus 20 % for the mixing of the angles.
        let grid = h.head_track(100.0).unwrap();
        assert_eq!(grid.n_frames(), (4.0 * 100.0) as usize + 1);
        let w = worst_vs_truth(&grid);
        let bound = 1.2 * 362.0 / (8.0 * rate * rate);
        assert!(w < bound, "{rate} Hz to 100 Hz: {w} deg (bound {bound})");
        std::fs::remove_file(path).unwrap();
    }
}

#[test]
fn relative_to_the_torso() {
    // The body turns on the root and the head carries the truth relative to the neck's
    // frame: a neck-relative track recovers the truth, a world track does not.
    let b = Body {
        sway: true,
        ..Body::default()
    };
    let bvh = body(&b);
    // Re-pose: head local = truth expressed relative to the neck at rest (neck = I at t = 0
    // only if the sway and spine/neck motion vanish there; they do).
    let n = bvh.n_frames();
    let g_neck = bvh.global_rotations(2).unwrap();
    let mut rots: Vec<Vec<Mat3>> = (0..4)
        .map(|j| (0..n).map(|t| bvh.local_rotation(j, t)).collect())
        .collect();
    for t in 0..n {
        // head global = neck global * truth  =>  head local = truth.
        rots[3][t] = world_head(t as f64 / b.rate);
    }
    let trans: Vec<Vec<[f64; 3]>> = vec![vec![[0.0; 3]; n]; 4];
    let rel = Bvh::from_local_poses(
        Path::new("rel.bvh"),
        bvh.joints.clone(),
        bvh.frame_time,
        &rots,
        &trans,
    )
    .unwrap();
    let cfg = BvhHeadConfig {
        relative_to: Some("Neck".into()),
        ..BvhHeadConfig::new("Head")
    };
    let h = rel.head_rotation(&cfg).unwrap();
    let w = worst_vs_truth(&h.head_track(100.0).unwrap());
    assert!(w < 1e-9, "relative to the neck: {w} deg");
    let world = rel.head_rotation(&BvhHeadConfig::new("Head")).unwrap();
    assert!(worst_vs_truth(&world.head_track(100.0).unwrap()) > 1.0);
    // Relative to itself: no motion at all.
    let cfg = BvhHeadConfig {
        relative_to: Some("Head".into()),
        ..BvhHeadConfig::new("Head")
    };
    let tr = rel.head_rotation(&cfg).unwrap().head_track(100.0).unwrap();
    assert!(tr.data().iter().all(|v| v.abs() < 1e-9));
    let _ = g_neck;
}

#[test]
fn other_forward_axes() {
    // A head joint whose local -Z, +X or -X points forward at rest.
    let ry = |deg: f64| from_euler([1, 0, 2], [deg.to_radians(), 0.0, 0.0]);
    for (fwd, rest) in [
        (BvhForward::MinusZ, ry(180.0)),
        (BvhForward::PlusX, ry(-90.0)),
        (BvhForward::MinusX, ry(90.0)),
        (BvhForward::PlusZ, IDENTITY),
    ] {
        let bvh = body(&Body {
            head_rest: rest,
            ..Body::default()
        });
        let cfg = BvhHeadConfig {
            forward: fwd,
            ..BvhHeadConfig::new("Head")
        };
        let w = worst_vs_truth(&bvh.head_rotation(&cfg).unwrap().head_track(100.0).unwrap());
        assert!(w < 1e-9, "{fwd:?}: {w} deg");
    }
    // With the wrong axis the yaw is right (a heading offset cancels) but pitch and roll mix.
    let bvh = body(&Body {
        head_rest: ry(-90.0),
        ..Body::default()
    });
    let w = worst_vs_truth(
        &bvh.head_rotation(&BvhHeadConfig::new("Head"))
            .unwrap()
            .head_track(100.0)
            .unwrap(),
    );
    assert!(w > 1.0);
    // A forward axis that is vertical at the first frame is an error that says so.
    let up = from_euler([0, 1, 2], [-std::f64::consts::FRAC_PI_2, 0.0, 0.0]);
    let bvh = body(&Body {
        head_rest: up,
        ..Body::default()
    });
    let msg = bvh
        .head_rotation(&BvhHeadConfig::new("Head"))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("vertical") && msg.contains("--forward"),
        "{msg}"
    );
    assert!(BvhForward::parse("up").is_err());
}

#[test]
fn the_head_bvh_we_write_reads_back_to_the_same_angles() {
    // Markers turning and nodding at 100 Hz -> head-motion's BVH -> the BVH head path.
    let local = [
        [90.0, 40.0, 0.0],
        [90.0, -40.0, 0.0],
        [-90.0, 45.0, 10.0],
        [-90.0, -45.0, 10.0],
    ];
    let frames = 400;
    let pos = Array3::from_shape_fn((frames, 4, 3), |(t, m, k)| {
        let [p, y, r] = truth(t as f64 / 100.0).map(f64::to_radians);
        let v = hms_mocap::rotation::apply(&from_pitch_yaw_roll(p, y, r), &local[m]);
        [v[0] + 100.0, v[1] - 50.0, v[2] + 1500.0][k]
    });
    let set = MarkerSet::new(
        pos,
        100.0,
        ["LF", "RF", "LB", "RB"].map(String::from).to_vec(),
        "mm",
    )
    .unwrap();
    let cfg = HeadConfig::new(
        &["LF", "RF", "LB", "RB"],
        &["LF", "RF"],
        &["LB", "RB"],
        UpAxis::Z,
    )
    .unwrap();
    let head = head_rotation(&set, &cfg).unwrap();
    for rate in [100.0, 60.0] {
        let want = head.head_track(rate).unwrap();
        let (_, rots) = head.resample(rate).unwrap();
        let path =
            std::env::temp_dir().join(format!("hms-bvh-rt-{}-{rate}.bvh", std::process::id()));
        write_bvh(&path, "Head", &rots, rate).unwrap();
        let src = read_head(&path, &HeadSpec::Joint(BvhHeadConfig::new("Head"))).unwrap();
        assert_eq!(src.rate, rate);
        let got = src.head.head_track(rate).unwrap();
        assert_eq!(got.n_frames(), want.n_frames());
        let worst = got
            .data()
            .iter()
            .zip(want.data().iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "{rate} Hz: {worst} deg");
        std::fs::remove_file(path).unwrap();
    }
}

fn msg(text: &str) -> String {
    parse_bvh(text, Path::new("bad.bvh"))
        .unwrap_err()
        .to_string()
}

const ONE: &str = "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\tJOINT Neck\n\t{\n\t\tOFFSET 0 50 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t\tJOINT Head\n\t\t{\n\t\t\tOFFSET 0 10 0\n\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t\t\tEnd Site\n\t\t\t{\n\t\t\t\tOFFSET 0 10 0\n\t\t\t}\n\t\t}\n\t}\n}\nMOTION\nFrames: 3\nFrame Time: 0.033333\n0 90 0 0 0 0 0 0 0 1 2 3\n0 90 0 0 0 0 0 0 0 2 3 4\n0 90 0 0 0 0 0 0 0 3 4 5\n";

#[test]
fn bad_input_names_the_file_and_line() {
    let good = parse_bvh(ONE, Path::new("good.bvh")).unwrap();
    assert_eq!(good.rate, 30.0);
    assert_eq!(good.joints.len(), 3);
    // A joint the file lacks: the joints it has are listed.
    let e = good
        .head_rotation(&BvhHeadConfig::new("Skull"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("good.bvh") && e.contains("\"Skull\"") && e.contains("Hips, Neck, Head"),
        "{e}"
    );
    // Case and prefixes: `head`, `mixamorig:Head`.
    assert_eq!(good.joint_index("head").unwrap(), 2);
    let mixamo = parse_bvh(
        &ONE.replace("JOINT Head", "JOINT mixamorig:Head"),
        Path::new("m.bvh"),
    )
    .unwrap();
    assert_eq!(mixamo.joint_index("Head").unwrap(), 2);
    // A truncated MOTION section, and Frames: 99999999999999 in a small file (no huge
    // allocation: the rows are counted, not preallocated).
    let e = msg(&ONE.replace("Frames: 3", "Frames: 5"));
    assert!(
        e.contains("bad.bvh") && e.contains("truncated") && e.contains("Frames: 5 but 3 rows"),
        "{e}"
    );
    let e = msg(&ONE.replace("Frames: 3", "Frames: 99999999999999"));
    assert!(e.contains("truncated"), "{e}");
    let cut = &ONE[..ONE.len() - 8];
    let e = msg(cut);
    assert!(
        e.contains("line 26") && e.contains("values for 12 channels"),
        "{e}"
    );
    // A row with the wrong number of values.
    let e = msg(&ONE.replace("0 90 0 0 0 0 0 0 0 2 3 4", "0 90 0 0 0 0 0 0 0 2 3 4 5"));
    assert!(
        e.contains("line 25") && e.contains("13 values for 12 channels"),
        "{e}"
    );
    // Frame Time 0, negative, NaN, absurd rates.
    for (ft, needle) in [
        ("0", "positive"),
        ("-0.01", "positive"),
        ("nan", "positive"),
        ("1e-30", "10..10000 Hz"),
        ("20", "10..10000 Hz"),
        ("abc", "not a number"),
    ] {
        let e = msg(&ONE.replace("0.033333", ft));
        assert!(e.contains("line 23") && e.contains(needle), "{ft}: {e}");
    }
    // NaN and infinite values, named by line, joint and channel.
    let e = msg(&ONE.replace("0 90 0 0 0 0 0 0 0 3 4 5", "0 90 0 0 0 0 0 nan 0 3 4 5"));
    assert!(
        e.contains("line 26") && e.contains("Neck Xrotation") && e.contains("nan"),
        "{e}"
    );
    let e = msg(&ONE.replace("0 90 0 0 0 0 0 0 0 3 4 5", "0 90 0 0 0 0 0 0 0 3 inf 5"));
    assert!(e.contains("line 26") && e.contains("Head Xrotation"), "{e}");
    // A joint on the head's chain without a CHANNELS line.
    let nochan = ONE
        .replace(
            "\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t\tJOINT Head",
            "\t\tJOINT Head",
        )
        .replace(" 0 0 0 1 2 3\n", " 1 2 3\n")
        .replace(" 0 0 0 2 3 4\n", " 2 3 4\n")
        .replace(" 0 0 0 3 4 5\n", " 3 4 5\n");
    let b = parse_bvh(&nochan, Path::new("nochan.bvh")).unwrap();
    let e = b
        .head_rotation(&BvhHeadConfig::new("Head"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("nochan.bvh")
            && e.contains("line 6")
            && e.contains("Neck")
            && e.contains("no CHANNELS"),
        "{e}"
    );
    // Malformed hierarchies.
    assert!(msg("HIERARCHY\nROOT A\n{\nOFFSET 0 0\n}\nMOTION\n").contains("OFFSET needs 3"));
    assert!(
        msg("HIERARCHY\nROOT A\n{\nCHANNELS 2 Xrotation\n}\nMOTION\n")
            .contains("CHANNELS says 2, lists 1")
    );
    assert!(
        msg("HIERARCHY\nROOT A\n{\nCHANNELS 1 Wrotation\n}\nMOTION\n").contains("unknown channel")
    );
    assert!(msg(
        "HIERARCHY\nROOT A\n{\nCHANNELS 1 Xrotation\nMOTION\nFrames: 0\nFrame Time: 0.01\n"
    )
    .contains("not closed"));
    assert!(msg("HIERARCHY\nROOT A\n{\nCHANNELS 1 Xrotation\n}\n").contains("no MOTION"));
    assert!(msg("hello\n").contains("expected HIERARCHY"));
    assert!(msg("").contains("empty"));
    // One channel, and no frames: read; head motion needs 2 frames.
    let one = parse_bvh("HIERARCHY\nROOT Head\n{\nOFFSET 0 0 0\nCHANNELS 1 Yrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n0\n10\n", Path::new("o.bvh")).unwrap();
    let tr = one
        .head_rotation(&BvhHeadConfig::new("Head"))
        .unwrap()
        .head_track(100.0)
        .unwrap();
    assert!(
        (tr.data()[[1, 1]] - 10.0).abs() < 1e-9,
        "Yrotation in the BVH world is yaw"
    );
    let none = parse_bvh(
        &ONE.replace("Frames: 3", "Frames: 0").replace(
            "0 90 0 0 0 0 0 0 0 1 2 3\n0 90 0 0 0 0 0 0 0 2 3 4\n0 90 0 0 0 0 0 0 0 3 4 5\n",
            "",
        ),
        Path::new("n.bvh"),
    )
    .unwrap();
    assert!(matches!(
        none.head_rotation(&BvhHeadConfig::new("Head")),
        Err(MocapError::TooFewFrames { .. })
    ));
    // A marker spec for a BVH file and the other way round.
    let e = read_head(
        Path::new("x.bvh"),
        &HeadSpec::Markers(HeadConfig::new(&["A", "B", "C"], &["A"], &["B"], UpAxis::Z).unwrap()),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--joint"), "{e}");
}

#[test]
fn frame_time_rounding_and_extra_rows() {
    for (ft, rate) in [
        ("0.008333", 120.0),
        ("0.0083333333", 120.0),
        ("0.011111", 90.0),
        ("0.0333", 30.0),
        ("0.01", 100.0),
        ("0.008", 125.0),
        ("0.0166667", 60.0),
    ] {
        let b = parse_bvh(&ONE.replace("0.033333", ft), Path::new("r.bvh")).unwrap();
        assert_eq!(b.rate, rate, "{ft}");
    }
    // A frame time that is not a rounded 1/n keeps its own rate.
    let b = parse_bvh(&ONE.replace("0.033333", "0.0337"), Path::new("r.bvh")).unwrap();
    assert!((b.rate - 1.0 / 0.0337).abs() < 1e-9);
    let b = parse_bvh(
        &format!("{ONE}0 90 0 0 0 0 0 0 0 3 4 5\n"),
        Path::new("x.bvh"),
    )
    .unwrap();
    assert_eq!(b.n_frames(), 3);
    assert!(b.warnings[0].contains("1 row(s) after the 3 frames"));
}
