"""Video export: frames piped to ffmpeg, encoded as H.264 in an MP4 (with the audio
muxed in when given), written atomically."""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile

import numpy as np

from ..decoder.atomic import output_target
from ..decoder.errors import InputError, Mpeg4FaceError, OutputError


def ffmpeg_executable() -> str:
    exe = shutil.which("ffmpeg")
    if not exe:
        raise Mpeg4FaceError("ffmpeg is needed for video export and was not found "
                             "(on Debian/Ubuntu: apt-get install ffmpeg)")
    return exe


class VideoWriter:
    """``with VideoWriter("out.mp4", (w, h), fps, audio="a.wav") as v: v.write(rgb)``.

    The file appears only when :meth:`close` succeeds; on any error the partial output
    is removed.
    """

    def __init__(self, path: str | os.PathLike, size: tuple[int, int], fps: float,
                 audio: str | None = None, crf: int = 18, preset: str = "ultrafast"):
        self.path = os.fspath(path)
        w, h = size
        if w % 2 or h % 2:
            raise InputError(f"video size {w}x{h} must be even in both directions (H.264, 4:2:0)", "--size")
        self._target, special = output_target(self.path)
        if special:
            raise OutputError(f"{self.path}: is a device, FIFO or socket; a video is written to a regular file")
        folder = os.path.dirname(os.path.abspath(self._target))
        if not os.path.isdir(folder):
            raise OutputError(f"{self.path}: folder {folder} does not exist")
        try:
            fd, self._tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".mp4", dir=folder)
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot write here ({exc.strerror})") from None
        os.close(fd)
        self.size = (w, h)
        self.frames = 0
        self.fps = float(fps)
        cmd = [ffmpeg_executable(), "-hide_banner", "-loglevel", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-framerate", f"{fps:g}", "-i", "-"]
        if audio:
            cmd += ["-i", os.fspath(audio)]
        cmd += ["-map", "0:v:0"]
        if audio:
            cmd += ["-map", "1:a:0", "-c:a", "aac", "-b:a", "160k"]
        cmd += ["-c:v", "libx264", "-preset", preset, "-crf", str(crf), "-pix_fmt", "yuv420p",
                "-r", f"{fps:g}", "-movflags", "+faststart", "-f", "mp4", self._tmp]
        self._audio = audio
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE)

    def write(self, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        if (w, h) != self.size:
            raise ValueError(f"frame is {w}x{h}, the video {self.size[0]}x{self.size[1]}")
        try:
            self._proc.stdin.write(np.ascontiguousarray(rgb[..., :3], np.uint8).tobytes())
        except BrokenPipeError:
            self._fail()
        self.frames += 1

    def _fail(self):
        err = self._proc.stderr.read().decode("utf-8", "replace").strip() if self._proc.stderr else ""
        self.abort()
        raise OutputError(f"{self.path}: ffmpeg failed: {err or 'unknown error'}")

    def close(self) -> None:
        try:
            self._proc.stdin.close()
        except BrokenPipeError:
            pass
        code = self._proc.wait()
        err = self._proc.stderr.read().decode("utf-8", "replace").strip()
        if code != 0:
            self.abort()
            raise OutputError(f"{self.path}: ffmpeg failed ({err or f'exit status {code}'})")
        os.chmod(self._tmp, 0o644)
        os.replace(self._tmp, self._target)

    def abort(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        if os.path.exists(self._tmp):
            os.unlink(self._tmp)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def probe(path: str) -> dict:
    """Streams of a media file as ffprobe sees them (used by tests and checks)."""
    import json

    exe = shutil.which("ffprobe")
    if not exe:
        raise Mpeg4FaceError("ffprobe was not found (apt-get install ffmpeg)")
    out = subprocess.run([exe, "-v", "error", "-count_frames", "-show_streams", "-of", "json", path],
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)
