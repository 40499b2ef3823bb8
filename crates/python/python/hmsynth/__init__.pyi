"""Type stubs of hmsynth (the extension module ``hmsynth._hmsynth``)."""

import os
from typing import Literal, Optional, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str
#: Frames per second of features, head motion and synthesis (10 ms frames).
FRAME_RATE: float
#: Default periodogram floor of the mel-cepstral analysis.
DEFAULT_MCEP_FLOOR: float

_Path = Union[str, os.PathLike[str]]
_Floats = npt.NDArray[Union[np.float32, np.float64]]
_F64 = npt.NDArray[np.float64]

class Error(Exception):
    """Base of every error hmsynth raises; its message is the Rust library's."""

class DataError(Error, ValueError):
    """Bad values, shapes, dtypes, options or file contents."""

class FileError(Error, OSError):
    """A file or folder that cannot be opened, read or written."""

def read_wav(path: _Path, channel: int = 0) -> Tuple[_F64, int]:
    """One channel of a WAV file: (float64 samples in [-1, 1), sample rate in Hz)."""

def features(
    audio: _Floats,
    rate: int,
    *,
    inversion: Optional[_Path] = None,
    mcep_floor: float = ...,
) -> _F64:
    """Speech features (T, 28), or (T, 52) with an inversion model, float64, 100 Hz."""

def head_motion(
    path: _Path,
    *,
    markers: Union[None, str, Sequence[str]] = None,
    front: Union[None, str, Sequence[str]] = None,
    back: Union[None, str, Sequence[str]] = None,
    up: Optional[Literal["x", "y", "z"]] = None,
    joint: Optional[str] = None,
    relative_to: Optional[str] = None,
    forward: Literal["+z", "-z", "+x", "-x"] = "+z",
    rate: float = 100.0,
) -> _F64:
    """Head motion (T, 9): pitch, yaw, roll (degrees), d_ and dd_ deltas, at `rate` Hz."""

class GlobalCca(TypedDict):
    mean: float
    first: float
    correlations: _F64

class LocalCca(TypedDict):
    score: float
    window: int
    hop: int
    windows: int
    per_pair: _F64
    per_window: _F64
    degenerate_windows: int

def cca(a: _Floats, b: _Floats, window: int = 300, hop: int = 1) -> Tuple[GlobalCca, LocalCca]:
    """Global and local CCA of original `a` and synthesised `b` (frames x columns)."""

class MotionStats(TypedDict):
    mean_velocity: float
    mean_acceleration: float
    mean_jerk: float

class Hellinger(TypedDict):
    bins: int
    velocity: float
    acceleration: float

class Frechet(TypedDict):
    window: int
    distance: float

class MotionMetrics(TypedDict):
    original: MotionStats
    synthesised: MotionStats
    hellinger: Hellinger
    frechet: Frechet

def motion_metrics(
    a: _Floats, b: _Floats, rate: float = 100.0, bins: int = 50, fd_window: int = 30
) -> MotionMetrics:
    """The motion metrics `cargo xtask cca` reports."""

def last_call_seconds() -> float:
    """Seconds the last call on this thread computed in Rust with the GIL released."""

class System:
    """A trained system bundle: speech in, pitch/yaw/roll out."""

    @staticmethod
    def load(path: _Path, speaker: Optional[str] = None) -> "System": ...
    @property
    def speakers(self) -> list[str]: ...
    @property
    def name(self) -> str: ...
    @property
    def path(self) -> str: ...
    @property
    def speech_columns(self) -> list[str]: ...
    def synthesise(
        self,
        audio: _Floats,
        rate: int,
        speaker: Optional[str] = None,
        *,
        scale: float = 1.0,
        smooth: Optional[int] = None,
        rate_out: Optional[float] = None,
        chunk_seconds: float = 50.0,
        blstm_halo_seconds: float = 2.0,
        blas_threads: int = 1,
        alive: float = 0.0,
        seed: int = 0,
    ) -> _F64:
        """Pitch, yaw, roll in degrees, (T, 3) float64 at 100 Hz (or `rate_out`)."""
    def synthesise_file(
        self,
        wav: _Path,
        channel: int = 0,
        speaker: Optional[str] = None,
        *,
        scale: float = 1.0,
        smooth: Optional[int] = None,
        rate_out: Optional[float] = None,
        chunk_seconds: float = 50.0,
        blstm_halo_seconds: float = 2.0,
        blas_threads: int = 1,
        alive: float = 0.0,
        seed: int = 0,
    ) -> _F64:
        """As `synthesise`, streaming a WAV file (`cargo xtask synth --wav`)."""
    def write_bvh(self, motion: _Floats, path: _Path, rate: float = 100.0) -> None:
        """Writes (T, 3) pitch/yaw/roll degrees as a single-joint BVH."""

class CacheSummary(TypedDict):
    id: str
    speaker: str
    split: str
    speech_source: Literal["computed", "cached", "rebuilt"]
    head_source: Literal["computed", "cached", "rebuilt"]
    frames: int
    trimmed_speech: Tuple[int, int]
    trimmed_head: Tuple[int, int]

class Corpus:
    """A corpus manifest and its content-keyed feature cache."""

    def __init__(self, manifest: _Path, cache: Optional[_Path] = None) -> None: ...
    @property
    def name(self) -> str: ...
    @property
    def path(self) -> str: ...
    @property
    def cache(self) -> str: ...
    @property
    def speakers(self) -> list[str]: ...
    @property
    def ids(self) -> list[str]: ...
    @property
    def recordings(self) -> list[dict[str, object]]: ...
    def load(self, id: str) -> dict[str, object]:
        """Speech (T, 28) and head (T, 9) arrays of one recording plus its summary."""
    def cache_features(self, id: str) -> CacheSummary:
        """Fills the cache for one recording (or finds it there); no arrays returned."""
