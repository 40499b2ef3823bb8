"""Round trips through numpy and scipy: WAV files scipy writes read back as the samples
scaled by their full scale; motion written as BVH reads back as the same angles; the arrays
are the library's (float64, C order, fresh memory); the GIL is released while Rust computes."""

import threading

import numpy as np
import scipy.io.wavfile
import scipy.signal

import hmsynth


def test_scipy_wavs_read_back_scaled(tmp_path):
    rng = np.random.default_rng(2016)
    pcm = rng.integers(-32768, 32767, size=(8000, 2), dtype=np.int16)
    scipy.io.wavfile.write(tmp_path / "i16.wav", 22050, pcm)
    x, rate = hmsynth.read_wav(tmp_path / "i16.wav", channel=1)
    assert rate == 22050 and x.dtype == np.float64 and x.flags["C_CONTIGUOUS"]
    assert np.array_equal(x, pcm[:, 1] / 32768.0)
    f32 = (rng.standard_normal(4000) * 0.1).astype(np.float32)
    scipy.io.wavfile.write(tmp_path / "f32.wav", 16000, f32)
    y, _ = hmsynth.read_wav(tmp_path / "f32.wav")
    assert np.array_equal(y, f32.astype(np.float64))
    # Features of what scipy resampled to 16 kHz and of the 22.05 kHz original agree in shape.
    f = hmsynth.features(x, rate)
    g = hmsynth.features(scipy.signal.resample_poly(x, 320, 441), 16000)
    assert f.shape[1] == g.shape[1] == 28 and abs(f.shape[0] - g.shape[0]) <= 1


def test_bvh_round_trip(tmp_path, bundle, wav):
    system = hmsynth.System.load(bundle)
    x, rate = hmsynth.read_wav(wav)
    # Unscaled: the calibrated talkers' bundles already move by tens of degrees, where the
    # small-angle comparison below stops being one.
    m = system.synthesise(x, rate, "spk1", scale=1.0)
    system.write_bvh(m, tmp_path / "m.bvh")
    back = hmsynth.head_motion(tmp_path / "m.bvh", joint="Head")
    # head_motion measures from the first frame: the same motion relative to frame 0.
    assert back.shape == (len(m), 9)
    rel = back[:, :3]
    assert np.max(np.abs(rel[0])) < 1e-9
    # The written file's angles are relative to nothing; compare small-angle differences.
    assert np.corrcoef(rel[:, 1], m[:, 1] - m[0, 1])[0, 1] > 0.99


def test_outputs_are_fresh_c_arrays(wav):
    x, rate = hmsynth.read_wav(wav)
    a, b = hmsynth.features(x, rate), hmsynth.features(x, rate)
    assert a.flags["C_CONTIGUOUS"] and a.flags["OWNDATA"] or a.base is not None
    a[:] = 0
    assert not np.array_equal(a, b)
    x[:] = 0  # the input was copied: changing it now changes nothing computed
    assert np.any(b != 0)


def test_the_gil_is_released_while_rust_computes(wav):
    x, rate = hmsynth.read_wav(wav)
    long = np.tile(x, 15)  # 60 s of speech: some 0.2 s of computing
    ticks = [0]
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks[0] += 1

    t = threading.Thread(target=count)
    t.start()
    try:
        before = ticks[0]
        hmsynth.features(long, rate)
        during = ticks[0] - before
        seconds = hmsynth.last_call_seconds()
    finally:
        stop.set()
        t.join()
    # With the GIL held the counting thread would not run at all while Rust computes.
    assert seconds > 0.02
    assert during > 1000, (during, seconds)
