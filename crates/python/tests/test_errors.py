"""Hostile inputs: every one a clear hmsynth exception (DataError is a ValueError, FileError
an OSError) whose message names the argument or file, the field and the value; none a crash."""

import numpy as np
import pytest

import hmsynth

SECOND = np.sin(np.linspace(0, 2000, 16000)) * 0.1


def raises(kind, needles, f, *args, **kwargs):
    with pytest.raises(kind) as e:
        f(*args, **kwargs)
    assert isinstance(e.value, hmsynth.Error)
    for n in needles:
        assert n in str(e.value), (n, str(e.value))
    return e.value


def test_the_exception_classes():
    assert issubclass(hmsynth.DataError, hmsynth.Error)
    assert issubclass(hmsynth.DataError, ValueError)
    assert issubclass(hmsynth.FileError, hmsynth.Error)
    assert issubclass(hmsynth.FileError, OSError)
    assert not issubclass(hmsynth.DataError, OSError)


@pytest.mark.parametrize(
    "audio, needles",
    [
        (SECOND.astype(np.int16), ["audio", "int16", "float32 or float64"]),
        (SECOND.astype(np.complex128), ["audio", "complex128"]),
        (SECOND.reshape(-1, 1), ["audio", "1 dimension", "[16000, 1]"]),
        (np.zeros(0), ["audio", "empty"]),
        (np.array([0.0, np.nan, 0.0] * 1000), ["audio", "NaN", "sample 1"]),
        (np.array([0.0, 0.0, np.inf] * 1000), ["audio", "inf", "sample 2"]),
        (np.broadcast_to(np.float64(0), (1 << 40,)), ["audio", "1099511627776 elements"]),
        ([0.0] * 1000, ["audio", "numpy array", "list"]),
        (np.zeros(100), ["audio", "at least 400"]),
    ],
)
def test_bad_audio(audio, needles):
    raises(hmsynth.DataError, needles, hmsynth.features, audio, 16000)


@pytest.mark.parametrize("rate", [3, -16000, 10**7, 16000.5, "16k", True])
def test_bad_rates(rate):
    raises(hmsynth.DataError, ["rate"], hmsynth.features, SECOND, rate)


def test_views_in_any_layout_and_float32_give_the_same_features():
    x = np.ascontiguousarray(SECOND.astype(np.float32).astype(np.float64))
    want = hmsynth.features(x, 16000)
    strided = np.repeat(x, 2)[::2]
    assert not strided.flags["C_CONTIGUOUS"]
    assert hmsynth.features(strided, 16000).tobytes() == want.tobytes()
    assert hmsynth.features(x.astype(np.float32), 16000).tobytes() == want.tobytes()
    assert hmsynth.features(x, 16000.0).tobytes() == want.tobytes()


def test_files_that_cannot_be_read(tmp_path, wav):
    raises(hmsynth.FileError, [str(tmp_path), "folder"], hmsynth.read_wav, tmp_path)
    missing = tmp_path / "missing.wav"
    raises(hmsynth.FileError, [str(missing)], hmsynth.read_wav, missing)
    junk = tmp_path / "junk.wav"
    junk.write_bytes(b"RIFF1234WAVEjunk" * 10)
    raises(hmsynth.DataError, [str(junk)], hmsynth.read_wav, junk)
    raises(hmsynth.DataError, ["channel 3"], hmsynth.read_wav, wav, channel=3)
    raises(hmsynth.DataError, ["channel", "negative"], hmsynth.read_wav, wav, channel=-1)
    raises(hmsynth.FileError, [str(tmp_path)], hmsynth.features, SECOND, 16000,
           inversion=tmp_path)
    raises(hmsynth.DataError, ["mcep_floor"], hmsynth.features, SECOND, 16000,
           mcep_floor=1.0)


def test_bad_head_motion_requests(tmp_path, root, work):
    c3d = root / "fixtures" / "mocap" / "kinematics_tennis_serve.c3d"
    bvh = work / "sim" / "mocap" / "spk1_rec1.bvh"
    raises(hmsynth.DataError, ["markers=", "joint="], hmsynth.head_motion, c3d)
    raises(hmsynth.DataError, ["NOSE"], hmsynth.head_motion, c3d,
           markers="LFHD,RFHD,NOSE", front="LFHD", back="NOSE")
    raises(hmsynth.DataError, [str(c3d), "joint"], hmsynth.head_motion, c3d, joint="Head")
    raises(hmsynth.DataError, [str(bvh)], hmsynth.head_motion, bvh, joint="Nose")
    raises(hmsynth.DataError, ["up", "w"], hmsynth.head_motion, c3d,
           markers="LFHD,RFHD,LBHD", front="LFHD", back="LBHD", up="w")
    raises(hmsynth.DataError, ["rate"], hmsynth.head_motion, bvh, joint="Head", rate=5)
    raises(hmsynth.DataError, ["forward"], hmsynth.head_motion, bvh, joint="Head",
           forward="+y")
    raises(hmsynth.FileError, [str(tmp_path)], hmsynth.head_motion, tmp_path, joint="Head")


def test_bad_scores():
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    raises(hmsynth.DataError, ["a is 500 x 3 but b is 400 x 3"], hmsynth.cca, a, b[:400])
    raises(hmsynth.DataError, ["a", "2 dimensions"], hmsynth.cca, a[:, 0], b)
    const = a.copy()
    const[:, 1] = 4.0
    raises(hmsynth.DataError, ["a: column 1 is constant"], hmsynth.cca, const, b)
    nan = b.copy()
    nan[7, 2] = np.nan
    raises(hmsynth.DataError, ["b: non-finite value NaN at frame 7, column 2"], hmsynth.cca,
           a, nan)
    raises(hmsynth.DataError, ["window"], hmsynth.cca, a, b, window=2)
    raises(hmsynth.DataError, ["hop", "negative"], hmsynth.cca, a, b, hop=-1)
    raises(hmsynth.DataError, ["window"], hmsynth.cca, a, b, window=600)
    raises(hmsynth.DataError, ["bins"], hmsynth.motion_metrics, a, b, bins=0)
    raises(hmsynth.DataError, ["rate"], hmsynth.motion_metrics, a, b, rate=float("nan"))
    g, l = hmsynth.cca(a.T.copy().T, b.astype(np.float32))  # views and float32 are fine
    assert 0 <= g["mean"] <= 1 and l["windows"] == 201


def test_bad_systems_and_synthesis_options(tmp_path, bundle, wav):
    raises(hmsynth.FileError, [str(tmp_path)], hmsynth.System.load, tmp_path)
    raises(hmsynth.DataError, ["nobody", "spk1, spk2"], hmsynth.System.load, bundle,
           speaker="nobody")
    system = hmsynth.System.load(bundle)
    x, rate = hmsynth.read_wav(wav)
    raises(hmsynth.DataError, ["2 speakers", "speaker="], system.synthesise, x, rate)
    raises(hmsynth.DataError, ["nobody", "spk1, spk2"], system.synthesise, x, rate, "nobody")
    raises(hmsynth.DataError, ["scale"], system.synthesise, x, rate, "spk1", scale=-1)
    raises(hmsynth.DataError, ["smooth"], system.synthesise, x, rate, "spk1", smooth=4)
    raises(hmsynth.DataError, ["rate_out"], system.synthesise, x, rate, "spk1", rate_out=0)
    raises(hmsynth.DataError, ["chunk_seconds"], system.synthesise, x, rate, "spk1",
           chunk_seconds=0.1)
    for alive in [-1.0, np.nan, np.inf, 10.5]:
        raises(hmsynth.DataError, ["alive"], system.synthesise, x, rate, "spk1", alive=alive)
    raises(hmsynth.DataError, ["seed", "negative"], system.synthesise, x, rate, "spk1",
           alive=1.0, seed=-1)
    raises(hmsynth.DataError, ["at least 400"], system.synthesise, x[:100], rate, "spk1")
    late_nan = x.copy()
    late_nan[20000] = np.nan
    raises(hmsynth.DataError, ["audio", "NaN", "sample 20000"], system.synthesise, late_nan,
           rate, "spk1")
    raises(hmsynth.DataError, ["rate"], system.synthesise, x, 100, "spk1")
    raises(hmsynth.FileError, [str(tmp_path)], system.synthesise_file, tmp_path,
           speaker="spk1")
    raises(hmsynth.DataError, ["motion", "frames x 3"], system.write_bvh,
           np.zeros((10, 2)), tmp_path / "m.bvh")
    raises(hmsynth.FileError, [str(tmp_path)], system.write_bvh, np.zeros((10, 3)),
           tmp_path)
    # A failed write leaves an earlier file whole.
    good = tmp_path / "keep.bvh"
    system.write_bvh(np.zeros((10, 3)), good)
    before = good.read_bytes()
    raises(hmsynth.DataError, ["NaN"], system.write_bvh,
           np.full((10, 3), np.nan), good)
    assert good.read_bytes() == before


def test_bad_corpora(tmp_path, work):
    raises(hmsynth.FileError, [str(tmp_path)], hmsynth.Corpus, tmp_path)
    bad = tmp_path / "m.toml"
    bad.write_text("name = 3\n")
    raises(hmsynth.DataError, [str(bad)], hmsynth.Corpus, bad)
    c = hmsynth.Corpus(work / "sim" / "manifest.toml", cache=tmp_path / "cache")
    raises(hmsynth.DataError, ["no recording", "nobody"], c.load, "nobody")
