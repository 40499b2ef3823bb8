//! hms-nets in f64 against PyTorch 2.15 float64 golden values (`fixtures/nets/nets_golden.json`,
//! made by `fixtures/nets/make_refs.py`): forward outputs, loss, every parameter gradient, the
//! input gradient, and two SGD-momentum steps.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_nets::{Activation, Layer, LayerSpec, Loss, NetConfig, Network, SeqShape};
use ndarray::{Array1, Array2};
use serde_json::Value;
use std::path::PathBuf;

const TOL: f64 = 1e-9;

fn golden() -> Value {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/nets/nets_golden.json");
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(flat).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        _ => panic!("not numeric"),
    }
}

fn shape(v: &Value) -> Vec<usize> {
    v["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_u64().unwrap() as usize)
        .collect()
}

fn m2(v: &Value) -> Array2<f64> {
    let s = shape(v);
    Array2::from_shape_vec((s[0], s[1]), flat(&v["data"])).unwrap()
}

fn v1(v: &Value) -> Array1<f64> {
    Array1::from(flat(&v["data"]))
}

/// (B, T, C) batch-first -> time-major rows (t * B + b).
fn time_major(v: &Value) -> Array2<f64> {
    let s = shape(v);
    let (b, t, c) = (s[0], s[1], s[2]);
    let d = flat(&v["data"]);
    Array2::from_shape_fn((t * b, c), |(r, k)| {
        let (tt, bb) = (r / b, r % b);
        d[(bb * t + tt) * c + k]
    })
}

fn close(a: &[f64], b: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: length");
    let worst = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(worst <= TOL, "{what}: max abs error {worst:e}");
}

fn dense_net(g: &Value) -> Network<f64> {
    let cfg = NetConfig::new(
        5,
        vec![
            LayerSpec::Dense {
                units: 4,
                act: Activation::Tanh,
            },
            LayerSpec::Dense {
                units: 3,
                act: Activation::Tanh,
            },
            LayerSpec::Dense {
                units: 2,
                act: Activation::Linear,
            },
        ],
    )
    .unwrap();
    let tensors: Vec<Vec<f64>> = (0..3)
        .flat_map(|i| {
            [
                m2(&g["params"][format!("l{i}.weight")])
                    .into_raw_vec_and_offset()
                    .0,
                v1(&g["params"][format!("l{i}.bias")]).to_vec(),
            ]
        })
        .collect();
    let views: Vec<&[f64]> = tensors.iter().map(Vec::as_slice).collect();
    Network::<f64>::from_tensors(&cfg, &views).unwrap()
}

#[test]
fn dense_bottleneck_forward_loss_and_gradients() {
    let all = golden();
    let g = &all["dense"];
    let net = dense_net(g);
    let x = m2(&g["inputs"]["x"]);
    let t = m2(&g["inputs"]["target"]);
    let seq = SeqShape::frames(6);
    let tr = net.forward_trace(x.view(), seq).unwrap();
    close(
        tr.outputs[0].as_slice().unwrap(),
        &flat(&g["outputs"]["h1"]["data"]),
        "h1",
    );
    close(
        tr.outputs[1].as_slice().unwrap(),
        &flat(&g["outputs"]["bottleneck"]["data"]),
        "bottleneck",
    );
    close(
        tr.outputs[2].as_slice().unwrap(),
        &flat(&g["outputs"]["y"]["data"]),
        "y",
    );
    let bn = net.forward_to(x.view(), seq, Some(1)).unwrap();
    close(
        bn.as_slice().unwrap(),
        &flat(&g["outputs"]["bottleneck"]["data"]),
        "bottleneck via forward_to",
    );
    let (loss, grads, dx) = net
        .loss_and_grads(x.view(), t.view(), seq, Loss::ElementMean, true)
        .unwrap();
    assert!((loss - g["loss"].as_f64().unwrap()).abs() <= TOL);
    for (i, l) in grads.layers().iter().enumerate() {
        if let Layer::Dense(d) = l {
            close(
                d.w.as_slice().unwrap(),
                &flat(&g["grads"][format!("l{i}.weight")]["data"]),
                "dW",
            );
            close(
                d.b.as_slice().unwrap(),
                &flat(&g["grads"][format!("l{i}.bias")]["data"]),
                "db",
            );
        }
    }
    close(
        dx.unwrap().as_slice().unwrap(),
        &flat(&g["grads"]["x"]["data"]),
        "dx",
    );
}

#[test]
fn two_sgd_momentum_steps_match_torch_optim_sgd() {
    let all = golden();
    let g = &all["dense"];
    let mut net = dense_net(g);
    let x = m2(&g["inputs"]["x"]);
    let t = m2(&g["inputs"]["target"]);
    let sgd = &g["sgd_momentum"];
    let (lr, mu) = (
        sgd["lr"].as_f64().unwrap(),
        sgd["momentum"].as_f64().unwrap(),
    );
    let losses = flat(&sgd["losses_before_each_step"]);
    let mut vel = Network::<f64>::zeros(net.config()).unwrap();
    for step in 0..2 {
        let (loss, grads, _) = net
            .loss_and_grads(
                x.view(),
                t.view(),
                SeqShape::frames(6),
                Loss::ElementMean,
                false,
            )
            .unwrap();
        assert!((loss - losses[step]).abs() <= TOL);
        for ((p, gr), v) in net
            .tensors_mut()
            .into_iter()
            .zip(grads.tensors())
            .zip(vel.tensors_mut())
        {
            for ((pi, &gi), vi) in p.iter_mut().zip(gr).zip(v.iter_mut()) {
                *vi = mu * *vi + gi;
                *pi -= lr * *vi;
            }
        }
    }
    for (i, l) in net.layers().iter().enumerate() {
        if let Layer::Dense(d) = l {
            close(
                d.w.as_slice().unwrap(),
                &flat(&sgd["params_after"][format!("l{i}.weight")]["data"]),
                "W after",
            );
            close(
                d.b.as_slice().unwrap(),
                &flat(&sgd["params_after"][format!("l{i}.bias")]["data"]),
                "b after",
            );
        }
    }
}

#[test]
fn dense_blstm_forward_loss_and_gradients() {
    let all = golden();
    let g = &all["blstm"];
    let cfg = NetConfig::new(
        3,
        vec![
            LayerSpec::Dense {
                units: 5,
                act: Activation::Tanh,
            },
            LayerSpec::Dense {
                units: 5,
                act: Activation::Tanh,
            },
            LayerSpec::Blstm { cells: 4 },
            LayerSpec::Dense {
                units: 2,
                act: Activation::Linear,
            },
        ],
    )
    .unwrap();
    let p = &g["params"];
    // Tensors in the order of `Network::tensors`: dense (w, b); BLSTM forward (w_ih, w_hh,
    // b_ih, b_hh), then backward.
    let mut names: Vec<String> = vec![
        "pre1.weight".into(),
        "pre1.bias".into(),
        "pre2.weight".into(),
        "pre2.bias".into(),
    ];
    for suf in ["", "_reverse"] {
        for n in ["weight_ih", "weight_hh", "bias_ih", "bias_hh"] {
            names.push(format!("lstm.{n}_l0{suf}"));
        }
    }
    names.push("post.weight".into());
    names.push("post.bias".into());
    let tensors: Vec<Vec<f64>> = names.iter().map(|n| flat(&p[n.as_str()]["data"])).collect();
    let views: Vec<&[f64]> = tensors.iter().map(Vec::as_slice).collect();
    let net = Network::<f64>::from_tensors(&cfg, &views).unwrap();
    let x = time_major(&g["inputs"]["x"]);
    let t = time_major(&g["inputs"]["target"]);
    let seq = SeqShape { t: 7, b: 2 };
    let tr = net.forward_trace(x.view(), seq).unwrap();
    close(
        tr.outputs[1].as_slice().unwrap(),
        time_major(&g["outputs"]["pre2_out"]).as_slice().unwrap(),
        "pre2_out",
    );
    close(
        tr.outputs[2].as_slice().unwrap(),
        time_major(&g["outputs"]["blstm_out"]).as_slice().unwrap(),
        "blstm_out",
    );
    close(
        tr.outputs[3].as_slice().unwrap(),
        time_major(&g["outputs"]["y"]).as_slice().unwrap(),
        "y",
    );
    let (loss, grads, dx) = net
        .loss_and_grads(x.view(), t.view(), seq, Loss::ElementMean, true)
        .unwrap();
    assert!((loss - g["loss"].as_f64().unwrap()).abs() <= TOL);
    let gg = &g["grads"];
    if let (Layer::Dense(a), Layer::Dense(b), Layer::Dense(c)) =
        (&grads.layers()[0], &grads.layers()[1], &grads.layers()[3])
    {
        close(
            a.w.as_slice().unwrap(),
            &flat(&gg["pre1.weight"]["data"]),
            "pre1.weight",
        );
        close(
            a.b.as_slice().unwrap(),
            &flat(&gg["pre1.bias"]["data"]),
            "pre1.bias",
        );
        close(
            b.w.as_slice().unwrap(),
            &flat(&gg["pre2.weight"]["data"]),
            "pre2.weight",
        );
        close(
            b.b.as_slice().unwrap(),
            &flat(&gg["pre2.bias"]["data"]),
            "pre2.bias",
        );
        close(
            c.w.as_slice().unwrap(),
            &flat(&gg["post.weight"]["data"]),
            "post.weight",
        );
        close(
            c.b.as_slice().unwrap(),
            &flat(&gg["post.bias"]["data"]),
            "post.bias",
        );
    } else {
        panic!("layer kinds");
    }
    if let Layer::Blstm(b) = &grads.layers()[2] {
        for (dir, suf) in [(&b.fwd, ""), (&b.bwd, "_reverse")] {
            close(
                dir.w_ih.as_slice().unwrap(),
                &flat(&gg[format!("lstm.weight_ih_l0{suf}")]["data"]),
                "weight_ih",
            );
            close(
                dir.w_hh.as_slice().unwrap(),
                &flat(&gg[format!("lstm.weight_hh_l0{suf}")]["data"]),
                "weight_hh",
            );
            close(
                dir.b_ih.as_slice().unwrap(),
                &flat(&gg[format!("lstm.bias_ih_l0{suf}")]["data"]),
                "bias_ih",
            );
            close(
                dir.b_hh.as_slice().unwrap(),
                &flat(&gg[format!("lstm.bias_hh_l0{suf}")]["data"]),
                "bias_hh",
            );
        }
    }
    close(
        dx.unwrap().as_slice().unwrap(),
        time_major(&gg["x"]).as_slice().unwrap(),
        "dx",
    );
}
