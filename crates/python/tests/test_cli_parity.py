"""The bindings against the command line on the same inputs: every array bit-identical to
what `cargo xtask features / head-motion / synth / cca` writes."""

import json

import numpy as np
import pytest

import hmsynth


def same(a: np.ndarray, b: np.ndarray):
    """Bit-identical float64 arrays of one shape (NaN-free)."""
    assert a.dtype == np.float64 and b.dtype == np.float64
    assert a.shape == b.shape, (a.shape, b.shape)
    assert a.tobytes() == b.tobytes(), f"max |diff| {np.max(np.abs(a - b))}"


def test_features_match_the_cli(xtask, wav, tmp_path):
    out = tmp_path / "f.npy"
    xtask("features", "--wav", wav, "--out", out)
    x, rate = hmsynth.read_wav(wav)
    f = hmsynth.features(x, rate)
    assert f.shape == (400, 28) and f.flags["C_CONTIGUOUS"]
    same(f, np.load(out))


def test_features_with_inversion_match_the_cli(xtask, wav, work, tmp_path):
    out = tmp_path / "f52.npy"
    xtask("features", "--wav", wav, "--inversion", work / "inv.hmsinv", "--out", out)
    x, rate = hmsynth.read_wav(wav)
    f = hmsynth.features(x, rate, inversion=work / "inv.hmsinv")
    assert f.shape == (400, 52)
    same(f, np.load(out))


def test_a_second_channel_and_another_rate_match_the_cli(xtask, work, tmp_path):
    # The simulator's WAVs: another rate than 16 kHz is resampled alike.
    wav = work / "sim" / "audio" / "spk2_rec1.wav"
    out = tmp_path / "f.npy"
    xtask("features", "--wav", wav, "--mcep-floor", "1e-9", "--out", out)
    x, rate = hmsynth.read_wav(wav)
    same(hmsynth.features(x, rate, mcep_floor=1e-9), np.load(out))


def test_head_motion_from_c3d_matches_the_cli(xtask, root, tmp_path):
    c3d = root / "fixtures" / "mocap" / "kinematics_tennis_serve.c3d"
    out = tmp_path / "h.npy"
    xtask("head-motion", "--input", c3d, "--markers", "LFHD,RFHD,LBHD,RBHD",
          "--front", "LFHD,RFHD", "--back", "LBHD,RBHD", "--up", "z", "--rate", 60,
          "--out", out)
    h = hmsynth.head_motion(c3d, markers=["LFHD", "RFHD", "LBHD", "RBHD"],
                            front="LFHD,RFHD", back=["LBHD", "RBHD"], up="z", rate=60)
    assert h.shape[1] == 9
    same(h, np.load(out))


def test_head_motion_from_a_bvh_joint_matches_the_cli(xtask, work, tmp_path):
    bvh = work / "sim" / "mocap" / "spk1_rec1.bvh"
    out = tmp_path / "h.npy"
    xtask("head-motion", "--input", bvh, "--joint", "Head", "--relative-to", "Spine",
          "--out", out)
    h = hmsynth.head_motion(bvh, joint="Head", relative_to="Spine")
    same(h, np.load(out))


@pytest.mark.parametrize("relative_to", [None, "spine3"])
def test_head_motion_from_an_smplx_archive_matches_the_cli_and_scipy(xtask, root, tmp_path,
                                                                      relative_to):
    # fixtures/smplx: the simulator's SMPL-X archive and scipy's composition of its chain.
    npz = root / "fixtures" / "smplx" / "take.npz"
    out = tmp_path / "h.npy"
    flags = ["--relative-to", relative_to] if relative_to else []
    xtask("head-motion", "--input", npz, "--joint", "head", *flags, "--out", out)
    h = hmsynth.head_motion(npz, joint="head", relative_to=relative_to)
    same(h, np.load(out))
    golden = np.load(root / "fixtures" / "smplx" /
                     ("golden_rel_spine3.npy" if relative_to else "golden_world.npy"))
    assert np.max(np.abs(h[:, :3] - golden)) < 1e-9
    with pytest.raises(hmsynth.DataError, match="joint="):
        hmsynth.head_motion(npz)


@pytest.mark.parametrize(
    "flags, kwargs",
    [
        ([], {}),
        (["--scale", "2", "--smooth", "0"], {"scale": 2.0, "smooth": 0}),
        (["--rate", "25", "--chunk-seconds", "1"], {"rate_out": 25.0, "chunk_seconds": 1.0}),
        (["--alive", "1", "--seed", "3"], {"alive": 1.0, "seed": 3}),
    ],
)
def test_synthesis_matches_the_cli(xtask, bundle, wav, tmp_path, flags, kwargs):
    out = tmp_path / "m.npy"
    xtask("synth", "--model", bundle, "--wav", wav, "--speaker", "spk2", "--out", out,
          "--quiet", *flags)
    system = hmsynth.System.load(bundle)
    assert system.speakers == ["spk1", "spk2"] and system.name == "dnn"
    x, rate = hmsynth.read_wav(wav)
    m = system.synthesise(x, rate, "spk2", **kwargs)
    assert m.shape[1] == 3 and m.flags["C_CONTIGUOUS"]
    same(m, np.load(out))
    same(system.synthesise_file(wav, speaker="spk2", **kwargs), np.load(out))


def test_the_bvh_matches_the_cli(xtask, bundle, wav, tmp_path):
    out = tmp_path / "cli.bvh"
    xtask("synth", "--model", bundle, "--wav", wav, "--speaker", "spk1", "--out", out,
          "--quiet")
    system = hmsynth.System.load(bundle, speaker="spk1")
    assert system.speakers == ["spk1"]
    ours = tmp_path / "py.bvh"
    system.write_bvh(system.synthesise_file(wav), ours)
    assert ours.read_bytes() == out.read_bytes()


def test_cca_and_motion_metrics_match_the_cli(xtask, work, tmp_path):
    # Original and synthesised-like motion: two recordings' head tracks, trimmed alike.
    a_path, b_path = tmp_path / "a.npy", tmp_path / "b.npy"
    a = hmsynth.head_motion(work / "sim" / "mocap" / "spk1_rec1.bvh", joint="Head")[:, :3]
    b = hmsynth.head_motion(work / "sim" / "mocap" / "spk2_rec1.bvh", joint="Head")[:, :3]
    n = min(len(a), len(b))
    a, b = np.ascontiguousarray(a[:n]), np.ascontiguousarray(b[:n])
    np.save(a_path, a)
    np.save(b_path, b)
    report = tmp_path / "cca.json"
    xtask("cca", "--a", a_path, "--b", b_path, "--window", 200, "--hop", 3, "--bins", 40,
          "--fd-window", 20, "--out", report)
    cli = json.loads(report.read_text())
    g, l = hmsynth.cca(a, b, window=200, hop=3)
    assert g["mean"] == cli["global_cca"]["mean"]
    assert g["first"] == cli["global_cca"]["first"]
    assert g["correlations"].tolist() == cli["global_cca"]["correlations"]
    assert l["score"] == cli["local_cca"]["score"]
    assert l["windows"] == cli["local_cca"]["windows"]
    assert l["per_pair"].tolist() == cli["local_cca"]["per_pair"]
    assert l["degenerate_windows"] == cli["local_cca"]["degenerate_windows"]
    m = hmsynth.motion_metrics(a, b, rate=100.0, bins=40, fd_window=20)
    assert m["original"] == cli["motion"]["original"]
    assert m["synthesised"] == cli["motion"]["synthesised"]
    assert m["hellinger"] == cli["hellinger"]
    assert m["frechet"] == cli["frechet"]
