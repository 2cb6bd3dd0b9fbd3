"""WAV reading for the player and the video export."""
import numpy as np
import pytest
from mpeg4face.decoder.errors import InputError

from mpeg4face.audio import AudioOutput, read_wav


@pytest.mark.parametrize("dtype, scale", [(np.int16, 32767), (np.int32, 2**31 - 1), (np.float32, 1.0), (np.uint8, None)])
def test_reads_pcm_and_float_wavs(tmp_path, dtype, scale):
    from scipy.io import wavfile

    t = np.arange(8000) / 8000
    x = 0.5 * np.sin(2 * np.pi * 200 * t)
    data = (x * 127 + 128).astype(np.uint8) if scale is None else (x * scale).astype(dtype)
    path = tmp_path / "a.wav"
    wavfile.write(path, 8000, np.c_[data, data])
    w = read_wav(path)
    assert w.rate == 8000 and w.samples.shape == (8000, 2) and w.samples.dtype == np.float32
    assert w.duration == pytest.approx(1.0)
    assert np.allclose(w.samples[:, 0], x, atol=0.02)


def test_rejects_what_is_not_a_wav(tmp_path):
    f = tmp_path / "x.wav"
    f.write_bytes(b"ID3\x03\x00 an mp3 in disguise")
    with pytest.raises(InputError, match="not a WAV file"):
        read_wav(f)
    with pytest.raises(InputError, match="not found"):
        read_wav(tmp_path / "none.wav")
    with pytest.raises(InputError, match="folder"):
        read_wav(tmp_path)
    bad = tmp_path / "cut.wav"
    bad.write_bytes(b"RIFF\x24\x00\x00\x00WAVEfmt ")
    with pytest.raises(InputError, match="unreadable"):
        read_wav(bad)


def test_audio_output_clock_with_a_fake_device(tmp_path):
    from scipy.io import wavfile

    path = tmp_path / "a.wav"
    wavfile.write(path, 1000, np.zeros(3000, np.int16))
    wav = read_wav(path)

    class Stream:
        def __init__(self, cb, rate, ch):
            self.cb = cb

        def start(self):
            pass

        def stop(self):
            pass

        def close(self):
            pass

    out = AudioOutput(wav, Stream)
    buf = np.zeros((100, 1), np.float32)
    out._stream.cb(buf, 100, None, None)
    assert out.position() == 0.0                 # paused: nothing consumed
    out.resume()
    for _ in range(5):
        out._stream.cb(buf, 100, None, None)     # the device pulls 5 blocks of 0.1 s
    assert 0.5 <= out.position() < 0.6
    out.seek(2.0)
    out.pause()
    assert out.position() == pytest.approx(2.0)
