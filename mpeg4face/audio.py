"""WAV input and output, and audio output for the player (the audio clock leads playback).

Reading uses scipy (PCM 8/16/24/32-bit and float WAV).  Output uses the optional
``sounddevice`` package (PortAudio); where it, its library or an output device is
missing, :func:`open_output` says why and the player stays silent on the wall clock.
"""
from __future__ import annotations

import io
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from .decoder.errors import InputError
from .decoder.limits import MAX_WAV_FILE_BYTES
from .decoder.reading import read_input_file


@dataclass
class Wav:
    samples: np.ndarray      # (n, channels) float32 in [-1, 1]
    rate: int                # samples per second
    source: str

    @property
    def duration(self) -> float:
        return len(self.samples) / self.rate


def read_wav(path: str | os.PathLike) -> Wav:
    """Read a WAV file; anything else is a clear :class:`InputError`."""
    from scipy.io import wavfile

    path = os.fspath(path)
    data = read_input_file(path, "WAV file", MAX_WAV_FILE_BYTES)
    head = data[:12]
    if len(head) < 12 or head[:4] not in (b"RIFF", b"RIFX") or head[8:12] != b"WAVE":
        raise InputError("not a WAV file (no RIFF/WAVE header)", path)
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rate, data = wavfile.read(io.BytesIO(data))
    except Exception as exc:           # scipy's reader on hostile data: any failure is an unreadable file
        raise InputError(f"unreadable WAV file ({str(exc)[:200] or exc.__class__.__name__})", path) from None
    if not 1000 <= rate <= 384000:
        raise InputError(f"sample rate {rate} Hz is out of range", path)
    data = np.asarray(data)
    if data.ndim == 1:
        data = data[:, None]
    if data.shape[0] == 0:
        raise InputError("the WAV file holds no samples", path)
    if data.shape[1] > 8:
        raise InputError(f"{data.shape[1]} channels: at most 8 are supported", path)
    if data.shape[1] == 0:
        raise InputError("the WAV file has no channels", path)
    if data.dtype.kind not in "fiu":
        raise InputError(f"samples of type {data.dtype} are not PCM or float", path)
    if data.dtype.kind == "f":
        with np.errstate(all="ignore"):                    # float64 beyond float32: clipped below
            samples = np.clip(np.nan_to_num(data.astype(np.float32)), -1.0, 1.0)
    elif data.dtype == np.uint8:
        samples = (data.astype(np.float32) - 128.0) / 128.0
    else:
        samples = data.astype(np.float32) / float(np.iinfo(data.dtype).max)
    return Wav(np.ascontiguousarray(samples), int(rate), path)


def write_wav(path: str | os.PathLike, samples: np.ndarray, rate: int) -> None:
    """Mono 16-bit PCM WAV, written atomically."""
    import io

    from scipy.io import wavfile

    from .decoder.atomic import atomic_output

    buf = io.BytesIO()
    wavfile.write(buf, int(rate), np.asarray(samples, np.int16))
    with atomic_output(path, "wb") as fh:
        fh.write(buf.getvalue())


class AudioOutput:
    """Plays a :class:`Wav` and reports its position: the clock playback follows."""

    def __init__(self, wav: Wav, stream_factory):
        self.wav = wav
        self._pos = 0                       # next sample to play
        self._lock = threading.Lock()
        self._playing = False
        self._stamp = (0, time.perf_counter())    # (sample position, when it was reached)
        self._stream = stream_factory(self._callback, wav.rate, wav.samples.shape[1])
        self._stream.start()

    def _callback(self, outdata, frames, time_info, status):  # PortAudio's thread
        with self._lock:
            out = np.zeros((frames, self.wav.samples.shape[1]), np.float32)
            if self._playing:
                chunk = self.wav.samples[self._pos:self._pos + frames]
                out[:len(chunk)] = chunk
                self._pos += frames
            self._stamp = (self._pos, time.perf_counter())
        outdata[:] = out

    def position(self) -> float:
        """Seconds into the WAV (extrapolated between device callbacks)."""
        with self._lock:
            pos, stamp = self._stamp
            playing = self._playing
        t = pos / self.wav.rate
        if playing:
            t += time.perf_counter() - stamp
        return t

    def seek(self, seconds: float) -> None:
        with self._lock:
            self._pos = int(max(0.0, seconds) * self.wav.rate)
            self._stamp = (self._pos, time.perf_counter())

    def pause(self) -> None:
        with self._lock:
            self._playing = False

    def resume(self) -> None:
        with self._lock:
            self._playing = True
            self._stamp = (self._pos, time.perf_counter())

    def close(self) -> None:
        try:
            self._stream.stop()
            self._stream.close()
        except Exception:   # the device may already be gone
            pass


def open_output(wav: Wav) -> tuple[AudioOutput | None, str | None]:
    """``(output, None)``, or ``(None, reason)`` when no audio can be played here."""
    try:
        import sounddevice as sd
    except (ImportError, OSError) as exc:
        return None, f"no audio output ({exc.__class__.__name__}: {exc})"

    def factory(callback, rate, channels):
        return sd.OutputStream(samplerate=rate, channels=channels, dtype="float32", callback=callback)

    try:
        return AudioOutput(wav, factory), None
    except Exception as exc:     # PortAudio raises its own error types
        return None, f"no audio output device ({exc})"
