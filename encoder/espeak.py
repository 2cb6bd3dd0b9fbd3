"""Text to speech with eSpeak NG: the audio and its phonemes with their times.

The library (``libespeak-ng.so.1``, Debian package ``espeak-ng``) is driven through
ctypes in synchronous mode with phoneme events on, so every phoneme comes with the exact
sample at which it starts in the synthesised audio (no alignment guesswork).  Phoneme
names are eSpeak's ASCII mnemonics (``h @ l oU``, ``tS``, ``_:`` for pauses); their
interpretation lives in :mod:`.lipsync`.

``MPEG4FACE_ESPEAK_LIBRARY`` may name another library file (used by the tests to
simulate a machine without eSpeak NG).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..decoder.errors import InputError, Mpeg4FaceError
from ..decoder.limits import MAX_SPEECH_CHARS
from .lipsync import Phoneme

INSTALL_HINT = "install it with: apt-get install espeak-ng (Debian/Ubuntu), dnf install espeak-ng (Fedora), " \
               "brew install espeak-ng (macOS)"

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_INITIALIZE_DONT_EXIT = 0x8000
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_ENDPAUSE = 0x1000
_EVENT_LIST_TERMINATED = 0
_EVENT_PHONEME = 7
_EVENT_MSG_TERMINATED = 6
_PARAM_RATE = 1
_PARAM_PITCH = 3
RATE_RANGE = (80, 450)          # words per minute, eSpeak's limits
MAX_TEXT = MAX_SPEECH_CHARS      # characters


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint), ("text_position", ctypes.c_int),
                ("length", ctypes.c_int), ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", ctypes.c_char * 8)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event))


class SpeechUnavailable(Mpeg4FaceError):
    """eSpeak NG is not installed (or its library cannot be loaded)."""


@dataclass
class Speech:
    """Synthesised speech: mono int16 ``samples`` at ``rate`` Hz and its phonemes."""

    samples: np.ndarray
    rate: int
    phonemes: list[Phoneme]
    voice: str
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return len(self.samples) / self.rate


_lock = threading.Lock()
_engine: "_Engine | None" = None


class _Engine:
    def __init__(self):
        name = os.environ.get("MPEG4FACE_ESPEAK_LIBRARY") or ctypes.util.find_library("espeak-ng") \
            or "libespeak-ng.so.1"
        try:
            lib = ctypes.CDLL(name)
        except OSError:
            raise SpeechUnavailable(f"eSpeak NG is needed to speak text and its library ({name}) was not "
                                    f"found; {INSTALL_HINT}") from None
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_Synth.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                     ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
        rate = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, None,
                                     _INITIALIZE_PHONEME_EVENTS | _INITIALIZE_DONT_EXIT)
        if rate <= 0:
            raise SpeechUnavailable(f"eSpeak NG could not start (its voice data may be missing); {INSTALL_HINT}")
        self.lib = lib
        self.rate = int(rate)
        self._chunks: list[np.ndarray] = []
        self._events: list[tuple[int, str]] = []
        self._callback = _CALLBACK(self._collect)      # kept alive as long as the engine
        lib.espeak_SetSynthCallback(self._callback)

    def _collect(self, wav, n, events) -> int:
        if n > 0 and wav:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        i = 0
        while events[i].type != _EVENT_LIST_TERMINATED:
            e = events[i]
            if e.type == _EVENT_PHONEME:
                name = bytes(e.id).split(b"\0", 1)[0].decode("utf-8", "replace")
                self._events.append((int(e.sample), name))
            if e.type == _EVENT_MSG_TERMINATED:
                break
            i += 1
        return 0

    def speak(self, text: str, voice: str, rate: int) -> tuple[np.ndarray, list[tuple[int, str]]]:
        if self.lib.espeak_SetVoiceByName(voice.encode("utf-8")) != 0:
            raise InputError(f"eSpeak NG has no voice {voice!r} (espeak-ng --voices lists them)", "--voice")
        self.lib.espeak_SetParameter(_PARAM_RATE, int(rate), 0)
        self._chunks, self._events = [], []
        data = text.encode("utf-8") + b"\0"
        buf = ctypes.create_string_buffer(data, len(data))
        err = self.lib.espeak_Synth(buf, len(data), 0, _POS_CHARACTER, 0, _CHARS_UTF8 | _ENDPAUSE, None, None)
        if err != 0:
            raise Mpeg4FaceError(f"eSpeak NG failed to synthesise the text (error {err})")
        samples = np.concatenate(self._chunks) if self._chunks else np.zeros(0, np.int16)
        return samples.astype(np.int16), list(self._events)


def synthesize(text: str, voice: str = "en", rate: int = 175) -> Speech:
    """Speak ``text``: the audio and its timed phonemes (start times in seconds)."""
    global _engine
    if not isinstance(text, str) or not text.strip():
        raise InputError("there is no text to say", "say")
    if len(text) > MAX_TEXT:
        raise InputError(f"the text has more than {MAX_TEXT} characters; at most {MAX_TEXT} are spoken at once",
                         "say")
    if "\0" in text:
        raise InputError("the text holds a NUL character", "say")
    if not RATE_RANGE[0] <= rate <= RATE_RANGE[1]:
        raise InputError(f"rate {rate} words per minute is out of range {RATE_RANGE[0]}..{RATE_RANGE[1]}", "--rate")
    started = time.perf_counter()
    with _lock:
        if _engine is None:
            _engine = _Engine()
        samples, events = _engine.speak(text, voice, rate)
        sr = _engine.rate
    phonemes = [Phoneme(name, sample / sr) for sample, name in events if name]
    return Speech(samples, sr, phonemes, voice, {"espeak": time.perf_counter() - started})
