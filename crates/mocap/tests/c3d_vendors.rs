//! C3D files as other writers produce them (issue 15): each test builds a small file byte by
//! byte (or with hms-mocap's writer) carrying one field that real writers get wrong, and checks
//! that the reader trusts what ezc3d / btk trust, reads the right data, and says what it read
//! past in `MarkerSet::warnings`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_mocap::{
    head_rotation, parse_c3d, read_c3d, write_c3d, HeadConfig, MarkerSet, MocapError, Processor,
    Storage, UpAxis,
};
use ndarray::Array3;
use std::path::{Path, PathBuf};

const LOCAL: [[f64; 3]; 4] = [
    [90.0, 40.0, 0.0],
    [90.0, -40.0, 0.0],
    [-90.0, 45.0, 10.0],
    [-90.0, -45.0, 10.0],
];

/// The head-marker position of marker `m` in frame `t`: a slow turn to the left.
fn truth(t: usize, m: usize) -> [f64; 3] {
    let a = (t as f64 * 0.2).to_radians();
    let [x, y, z] = LOCAL[m % 4];
    [
        x * a.cos() - y * a.sin(),
        x * a.sin() + y * a.cos(),
        z + 1500.0,
    ]
}

/// One parameter record: (group id, name, type, dims, data bytes); groups have a negative id
/// and type 0.
type Record = (i8, String, i8, Vec<u8>, Vec<u8>);

/// A hand-built Intel C3D: a parameter list in file order and header fields, each of which a
/// test may set to disagree with the rest.
struct Builder {
    frames: usize,
    points: usize,
    labels: Vec<String>,
    records: Vec<Record>,
    header_points: Option<u16>,
    header_first: u16,
    header_last: Option<u16>,
    header_scale: Option<f32>,
    header_start: Option<u16>,
    param_start: Option<i16>,
    declared_blocks: Option<u8>,
    processor: u8,
    float: bool,
    scale: f32,
    pad: bool,
    frames_param: Option<u16>,
    used_param: Option<u16>,
    long_frames: Option<f32>,
    trial: Option<(u32, u32)>,
}

impl Builder {
    fn new(frames: usize) -> Self {
        Self {
            frames,
            points: 4,
            labels: ["LF", "RF", "LB", "RB"].map(String::from).to_vec(),
            records: Vec::new(),
            header_points: None,
            header_first: 1,
            header_last: None,
            header_scale: None,
            header_start: None,
            param_start: None,
            declared_blocks: None,
            processor: 84,
            float: true,
            scale: -1.0,
            pad: true,
            frames_param: Some(frames as u16),
            used_param: None,
            long_frames: None,
            trial: None,
        }
    }

    fn chars(name: &str, gid: i8, items: &[String]) -> Record {
        let w = items.iter().map(String::len).max().unwrap_or(1).max(1);
        let mut d = Vec::new();
        for s in items {
            let mut b = s.as_bytes().to_vec();
            b.resize(w, b' ');
            d.extend(b);
        }
        (gid, name.into(), -1, vec![w as u8, items.len() as u8], d)
    }

    fn bytes(&self) -> Vec<u8> {
        let mut recs = vec![(-1i8, "POINT".to_string(), 0i8, vec![], vec![])];
        let int = |gid: i8, name: &str, v: u16| {
            (gid, name.to_string(), 2i8, vec![], v.to_le_bytes().to_vec())
        };
        let flt = |gid: i8, name: &str, v: f32| {
            (gid, name.to_string(), 4i8, vec![], v.to_le_bytes().to_vec())
        };
        recs.push(int(
            1,
            "USED",
            self.used_param.unwrap_or(self.points as u16),
        ));
        recs.push(flt(1, "SCALE", self.scale));
        recs.push(flt(1, "RATE", 100.0));
        if let Some(f) = self.frames_param {
            recs.push(int(1, "FRAMES", f));
        }
        if let Some(f) = self.long_frames {
            recs.push(flt(1, "LONG_FRAMES", f));
        }
        recs.push(Self::chars("UNITS", 1, &["mm".into()]));
        for (k, chunk) in self.labels.chunks(255).enumerate() {
            let name = if k == 0 {
                "LABELS".to_string()
            } else {
                format!("LABELS{}", k + 1)
            };
            recs.push(Self::chars(&name, 1, chunk));
        }
        if let Some((a, b)) = self.trial {
            recs.push((-2, "TRIAL".into(), 0, vec![], vec![]));
            let w = |v: u32| [(v & 0xFFFF) as u16, (v >> 16) as u16];
            for (name, v) in [("ACTUAL_START_FIELD", a), ("ACTUAL_END_FIELD", b)] {
                let d: Vec<u8> = w(v).iter().flat_map(|x| x.to_le_bytes()).collect();
                recs.push((2, name.into(), 2, vec![2], d));
            }
        }
        recs.extend(self.records.iter().cloned());
        recs.push(int(1, "DATA_START", 0));
        let size: usize = 4 + recs
            .iter()
            .map(|(_, n, ty, dims, d)| {
                2 + n.len() + 2 + if *ty == 0 { 0 } else { 2 + dims.len() } + d.len() + 1
            })
            .sum::<usize>();
        let blocks = size.div_ceil(512);
        let start = 2 + blocks as u16;
        let last = recs.len() - 1;
        recs[last] = int(
            1,
            "DATA_START",
            self.param_start.map(|v| v as u16).unwrap_or(start),
        );
        let mut p = vec![
            1u8,
            80,
            self.declared_blocks.unwrap_or(blocks as u8),
            self.processor,
        ];
        for (k, (gid, name, ty, dims, d)) in recs.iter().enumerate() {
            p.push(name.len() as u8);
            p.push(*gid as u8);
            p.extend(name.as_bytes());
            let body = if *ty == 0 { 0 } else { 2 + dims.len() } + d.len() + 1;
            let next: i16 = if k == last { 0 } else { 2 + body as i16 };
            p.extend(next.to_le_bytes());
            if *ty != 0 {
                p.push(*ty as u8);
                p.push(dims.len() as u8);
                p.extend(dims);
            }
            p.extend(d);
            p.push(0);
        }
        p.resize(blocks * 512, 0);
        let mut h = vec![2u8, 80];
        h.extend(
            self.header_points
                .unwrap_or(self.points as u16)
                .to_le_bytes(),
        );
        h.extend(0u16.to_le_bytes());
        h.extend(self.header_first.to_le_bytes());
        h.extend(
            self.header_last
                .unwrap_or(self.frames.min(65535) as u16)
                .to_le_bytes(),
        );
        h.extend(0u16.to_le_bytes());
        h.extend(self.header_scale.unwrap_or(self.scale).to_le_bytes());
        h.extend(self.header_start.unwrap_or(start).to_le_bytes());
        h.extend(0u16.to_le_bytes());
        h.extend(100f32.to_le_bytes());
        h.resize(512, 0);
        let mut out = h;
        out.extend(p);
        for t in 0..self.frames {
            for m in 0..self.points {
                let v = truth(t, m);
                if self.float {
                    for x in v {
                        out.extend((x as f32).to_le_bytes());
                    }
                    out.extend(0f32.to_le_bytes());
                } else {
                    for x in v {
                        out.extend(((x / self.scale as f64).round() as i16).to_le_bytes());
                    }
                    out.extend(0i16.to_le_bytes());
                }
            }
        }
        if self.pad {
            out.resize(out.len().div_ceil(512) * 512, 0);
        }
        out
    }
}

fn p() -> &'static Path {
    Path::new("vendor.c3d")
}

fn check_data(set: &MarkerSet, frames: usize, tol: f64) {
    assert_eq!(set.n_frames(), frames);
    for t in 0..frames {
        for m in 0..set.n_markers() {
            let v = truth(t, m);
            for k in 0..3 {
                assert!(
                    (set.positions[[t, m, k]] - v[k]).abs() <= tol,
                    "frame {t} marker {m}: {} vs {}",
                    set.positions[[t, m, k]],
                    v[k]
                );
            }
        }
    }
}

fn warned(set: &MarkerSet, needles: &[&str]) {
    let all = set.warnings.join("\n");
    for n in needles {
        assert!(all.contains(n), "no {n:?} in warnings:\n{all}");
    }
}

#[test]
fn clean_files_have_no_warnings() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mocap");
    for f in [
        "kinematics_tennis_serve.c3d",
        "kinematics_basket_sprint.c3d",
    ] {
        let set = read_c3d(&root.join(f)).unwrap();
        assert!(set.warnings.is_empty(), "{f}: {:?}", set.warnings);
    }
    let set = parse_c3d(&Builder::new(30).bytes(), p()).unwrap();
    assert!(set.warnings.is_empty(), "{:?}", set.warnings);
    check_data(&set, 30, 1e-3);
}

#[test]
fn optotrak_header_last_frame_disagrees_with_point_frames() {
    // The Optotrak case of issue 15: the header's last frame says 1149, POINT:FRAMES and the
    // data hold 29 frames (54 points there; 4 here).
    let mut b = Builder::new(29);
    b.header_last = Some(1149);
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    check_data(&set, 29, 1e-3);
    warned(
        &set,
        &[
            "frame counts disagree",
            "POINT:FRAMES = 29",
            "1..1149",
            "read POINT:FRAMES = 29",
        ],
    );
    // The same with a parameter section whose header declares too few blocks, so that
    // POINT:FRAMES sits past the declared end (btk reads on and warns).
    let mut b = Builder::new(29);
    b.header_last = Some(1149);
    b.labels = (0..4)
        .map(|k| {
            format!(
                "Subject_with_a_long_name_{k}:{}",
                ["LF", "RF", "LB", "RB"][k]
            )
        })
        .collect();
    b.records
        .push(Builder::chars("DESCRIPTIONS", 1, &vec!["x".repeat(100); 4]));
    let mut bytes = b.bytes();
    assert!(
        bytes[512 + 2] >= 2,
        "the test needs a multi-block parameter section"
    );
    bytes[512 + 2] = 1;
    let set = parse_c3d(&bytes, p()).unwrap();
    check_data(&set, 29, 1e-3);
    warned(&set, &["declares 1 block(s)", "read POINT:FRAMES = 29"]);
}

#[test]
fn point_used_versus_header_point_count() {
    // A header point count that disagrees: POINT:USED and the data agree.
    let mut b = Builder::new(40);
    b.header_points = Some(7);
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    assert_eq!(set.n_markers(), 4);
    check_data(&set, 40, 1e-3);
    warned(
        &set,
        &[
            "point counts disagree",
            "POINT:USED = 4",
            "header word 2 = 7",
            "read POINT:USED = 4",
        ],
    );
    // POINT:USED is the wrong one: 6 points do not fit the data, the header's 4 fit exactly.
    let mut b = Builder::new(40);
    b.used_param = Some(6);
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    assert_eq!(set.n_markers(), 4);
    check_data(&set, 40, 1e-3);
    warned(
        &set,
        &["read header word 2 = 4", "the data present contradict"],
    );
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

#[test]
fn data_start_disagreements() {
    // The header's data start points into the parameter section: POINT:DATA_START is read.
    let mut b = Builder::new(25);
    b.header_start = Some(2);
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    check_data(&set, 25, 1e-3);
    warned(
        &set,
        &["header word 9 = 2 points into the header or parameters"],
    );
    // POINT:DATA_START is wrong (past the data): the header's start fits the data exactly.
    let mut b = Builder::new(25);
    b.param_start = Some(40);
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    check_data(&set, 25, 1e-3);
    warned(
        &set,
        &[
            "data start blocks disagree",
            "POINT:DATA_START = 40",
            "read header word 9 = 3",
        ],
    );
    // Both point into the parameters: an error naming both.
    let mut b = Builder::new(25);
    b.param_start = Some(1);
    b.header_start = Some(2);
    let msg = parse_c3d(&b.bytes(), p()).unwrap_err().to_string();
    assert!(
        msg.contains("POINT:DATA_START = 1") && msg.contains("header word 9 = 2"),
        "{msg}"
    );
}

#[test]
fn scale_sign_disagreements() {
    // Float data, header scale positive (a writer that copies |SCALE|): the parameter is
    // trusted and the data fit it.
    let mut b = Builder::new(30);
    b.header_scale = Some(1.0);
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    check_data(&set, 30, 1e-3);
    warned(
        &set,
        &["storage disagree", "read the sign of POINT:SCALE: float32"],
    );
    // int16 data whose POINT:SCALE and header both say float (-0.1): the data size settles it.
    let mut b = Builder::new(30);
    b.float = false;
    b.scale = 0.1;
    let mut bytes = b.bytes();
    let pos = find(&bytes, b"SCALE").unwrap();
    let v = pos + 5 + 2 + 2;
    bytes[v..v + 4].copy_from_slice(&(-0.1f32).to_le_bytes());
    bytes[12..16].copy_from_slice(&(-0.1f32).to_le_bytes());
    let set = parse_c3d(&bytes, p()).unwrap();
    check_data(&set, 30, 0.05 + 1e-6);
    warned(&set, &["read the data size: int16"]);
}

#[test]
fn long_frames_above_65535() {
    // hms-mocap's writer: POINT:FRAMES = 65535, POINT:LONG_FRAMES and TRIAL fields.
    let n = 70_000;
    let pos = Array3::from_shape_fn((n, 1, 3), |(t, _, k)| truth(t % 1000, 0)[k]);
    let set = MarkerSet::new(pos, 100.0, vec!["LF".into()], "mm").unwrap();
    let path = std::env::temp_dir().join(format!("hms-vendor-long-{}.c3d", std::process::id()));
    write_c3d(&path, &set, Storage::Float, Processor::Intel).unwrap();
    let back = read_c3d(&path).unwrap();
    assert_eq!(back.n_frames(), n);
    assert!(back.warnings.is_empty(), "{:?}", back.warnings);
    assert!((back.positions[[69_999, 0, 0]] - truth(999, 0)[0]).abs() < 1e-3);
    std::fs::remove_file(&path).unwrap();
    // Vicon style: TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD only (no LONG_FRAMES).
    let mut b = Builder::new(66_000);
    b.points = 1;
    b.labels = vec!["LF".into()];
    b.frames_param = Some(65535);
    b.trial = Some((1, 66_000));
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    assert_eq!(set.n_frames(), 66_000);
    // POINT:FRAMES wrapped modulo 65536 (a writer's int16), with LONG_FRAMES: the data
    // decide for LONG_FRAMES.
    let mut b = Builder::new(66_000);
    b.points = 1;
    b.labels = vec!["LF".into()];
    b.frames_param = Some((66_000 % 65_536) as u16);
    b.long_frames = Some(66_000.0);
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    assert_eq!(set.n_frames(), 66_000);
    warned(&set, &["read POINT:LONG_FRAMES = 66000"]);
    // LONG_FRAMES of 3e38 (issue 14): frames x stride overflows; ignored for the
    // declared count the data hold, never a panic.
    for lf in [3e38f32, f32::INFINITY, f32::NAN, -5.0, 1e9] {
        let mut b = Builder::new(50);
        b.frames_param = Some(65535);
        b.long_frames = Some(lf);
        let set = parse_c3d(&b.bytes(), p()).unwrap();
        assert_eq!(set.n_frames(), 50, "LONG_FRAMES {lf}");
        assert!(!set.warnings.is_empty());
    }
}

#[test]
fn labels2_past_255_points() {
    let n_points = 300;
    let pos = Array3::from_shape_fn((5, n_points, 3), |(t, m, k)| (t * 1000 + m * 3 + k) as f64);
    let labels: Vec<String> = (0..n_points).map(|m| format!("Sub:M{m:03}")).collect();
    let set = MarkerSet::new(pos.clone(), 100.0, labels.clone(), "mm").unwrap();
    let path = std::env::temp_dir().join(format!("hms-vendor-l2-{}.c3d", std::process::id()));
    write_c3d(&path, &set, Storage::Float, Processor::Intel).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert!(find(&bytes, b"LABELS2").is_some());
    let back = read_c3d(&path).unwrap();
    assert_eq!(back.labels, labels);
    assert!(back.warnings.is_empty(), "{:?}", back.warnings);
    assert_eq!(back.index_of("M299").unwrap(), 299);
    assert_eq!(back.positions[[4, 299, 2]], pos[[4, 299, 2]]);
    std::fs::remove_file(&path).unwrap();
    // A writer that stops labelling at 255 (no LABELS2): the rest are named and warned about.
    let mut b = Builder::new(3);
    b.points = 260;
    b.labels = (0..255).map(|m| format!("M{m}")).collect();
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    assert_eq!(set.labels[259], "Point260");
    warned(&set, &["names 255 of 260 points"]);
}

#[test]
fn subject_prefixes() {
    // Two subjects with the same marker names: a bare name is ambiguous (both listed), the
    // full label or a case-insensitive one is exact.
    let mut b = Builder::new(20);
    b.points = 8;
    b.labels = [
        "Anna:LF", "Anna:RF", "Anna:LB", "Anna:RB", "Ben:LF", "Ben:RF", "Ben:LB", "Ben:RB",
    ]
    .map(String::from)
    .to_vec();
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    let e = set.index_of("LF").unwrap_err();
    assert!(matches!(e, MocapError::AmbiguousMarker { .. }));
    assert!(e.to_string().contains("Anna:LF") && e.to_string().contains("Ben:LF"));
    assert_eq!(set.index_of("Ben:LF").unwrap(), 4);
    assert_eq!(set.index_of("ben:lf").unwrap(), 4);
    let cfg = HeadConfig::new(
        &["Ben:LF", "Ben:RF", "Ben:LB", "Ben:RB"],
        &["Ben:LF", "Ben:RF"],
        &["Ben:LB", "Ben:RB"],
        UpAxis::Z,
    )
    .unwrap();
    let h = head_rotation(&set, &cfg).unwrap();
    let tr = h.head_track(100.0).unwrap();
    assert!((tr.data()[[19, 1]] - 19.0 * 0.2).abs() < 1e-3);
    // NUL-padded labels and a prefix with spaces around the colon.
    let mut b = Builder::new(20);
    b.labels = ["S 1 : LF\0\0", "S 1 : RF", "S 1 : LB", "S 1 : RB"]
        .map(String::from)
        .to_vec();
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    assert_eq!(set.labels[0], "S 1 : LF");
    assert_eq!(set.index_of("LF").unwrap(), 0);
}

#[test]
fn processor_types_one_to_three_and_missing_frame_counts() {
    let mut b = Builder::new(20);
    b.processor = 1;
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    check_data(&set, 20, 1e-3);
    warned(&set, &["processor type is 1, not 84"]);
    // No POINT:FRAMES and a header whose frames are nonsense, but a file that ends on its last
    // frame: the complete frames present are read.
    let mut b = Builder::new(33);
    b.frames_param = None;
    b.header_first = 10;
    b.header_last = Some(3);
    b.pad = false;
    let set = parse_c3d(&b.bytes(), p()).unwrap();
    check_data(&set, 33, 1e-3);
    // A file with POINT:FRAMES cut on a block boundary (as a partial copy often is) is not
    // read in part: truncation is an error.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/mocap");
    let tennis = std::fs::read(root.join("kinematics_tennis_serve.c3d")).unwrap();
    let msg = parse_c3d(&tennis[..596 * 512], p())
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("truncated") && msg.contains("1092 frames"),
        "{msg}"
    );
    // A file cut in the middle of a frame is not read: truncation is an error.
    let mut bytes = Builder::new(33).bytes();
    bytes.truncate(bytes.len() - 600);
    let msg = parse_c3d(&bytes, p()).unwrap_err().to_string();
    assert!(
        msg.contains("truncated") && msg.contains("33 frames"),
        "{msg}"
    );
}

#[test]
fn absurd_rates_are_errors_naming_the_field() {
    for rate in [1e-30f32, 0.5, 3e38, f32::NAN, f32::INFINITY, -100.0] {
        let mut bytes = Builder::new(20).bytes();
        let pos = find(&bytes, b"RATE").unwrap();
        let v = pos + 4 + 2 + 2;
        bytes[v..v + 4].copy_from_slice(&rate.to_le_bytes());
        bytes[20..24].copy_from_slice(&rate.to_le_bytes());
        let msg = parse_c3d(&bytes, p()).unwrap_err().to_string();
        assert!(
            msg.contains("vendor.c3d") && msg.contains("10..10000 Hz"),
            "{rate}: {msg}"
        );
    }
}
