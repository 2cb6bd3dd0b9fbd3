"""``track``: a video of a face -> a FAP stream (.fap), an FDP (JSON + photo + mesh) and a
side-by-side preview video.  Needs the ``track`` extra."""
from __future__ import annotations

import os
import sys

from .common import EXIT_OK, tell


def add_commands(sub) -> None:
    p = sub.add_parser("track", help="track a face in a video into a FAP stream and an FDP (needs the track extra)",
                       description="Track the face in VIDEO with MediaPipe FaceMesh and write what an MPEG-4 "
                       "sender sends: the FAP stream (head pose, jaw, lips, brows, cheeks, eyelids, gaze) and "
                       "the face's FDP (feature points, a photo texture and the tracked face surface as a "
                       "calibration mesh). The first second with a face (or --neutral-frames) must show the "
                       "face at rest, looking into the camera: it defines neutral and the FAPUs. "
                       "Needs: pip install -e '.[track]'.")
    p.add_argument("video", metavar="VIDEO", help="video file (anything OpenCV's FFmpeg reads: mp4, mkv, avi, ...)")
    p.add_argument("--out", metavar="FACE.fap", help="FAP stream to write (default: VIDEO with .fap)")
    p.add_argument("--fdp-out", metavar="FACE.json", help="also write the FDP: FACE.json, FACE_photo.png and "
                   "FACE_calibration.obj")
    p.add_argument("--preview", metavar="OUT.mp4", help="also write a preview: the video with its landmarks, and "
                   "the personalised head moving with the tracked FAPs, side by side")
    p.add_argument("--neutral-frames", metavar="A:B", help="the frames (A to B-1) that show the neutral face "
                   "(default: the first second of frames with a face)")
    p.add_argument("--no-smoothing", action="store_true", help="no One-Euro filtering (raw per-frame FAPs)")
    p.set_defaults(func=cmd_track)


def cmd_track(args) -> int:
    from ..decoder.atomic import check_writable
    from ..decoder.errors import InputError
    from ..decoder.stream.fap_file import write_fap
    from ..encoder.track import parse_neutral_frames, track_video
    from ..encoder.tracker import require_tracking

    require_tracking("mpeg4face track")
    out = args.out or os.path.splitext(args.video)[0] + ".fap"
    if not out.lower().endswith(".fap"):
        raise InputError(f"{out!r}: the FAP stream is written as .fap", "--out")
    check_writable(out)
    if args.fdp_out:
        if not args.fdp_out.lower().endswith(".json"):
            raise InputError(f"{args.fdp_out!r}: the FDP is written as .json", "--fdp-out")
        check_writable(args.fdp_out)
    if args.preview:
        if not args.preview.lower().endswith(".mp4"):
            raise InputError(f"{args.preview!r}: the preview is written as .mp4", "--preview")
        check_writable(args.preview)
        from ..render.video import ffmpeg_executable

        ffmpeg_executable()
    neutral = parse_neutral_frames(args.neutral_frames)
    result = track_video(args.video, neutral, smoothing=not args.no_smoothing, on_progress=_progress)
    for event in result.events:
        tell(f"mpeg4face track: {args.video}: {event}")
    write_fap(out, result.sequence)
    frames = result.seconds["frames"]
    rate = frames / max(result.seconds["landmarks"] + result.seconds["faps"], 1e-9)
    n = result.neutral
    tell(f"mpeg4face track: wrote {out}: {frames} frames at {result.fps:g} fps, {int(result.found.sum())} with a "
         f"face; neutral from frames {n.frames[0]}..{n.frames[1] - 1} (scatter {n.spread:.4f} ES0); "
         f"{rate:.1f} frames/s")
    fdp = None
    if args.fdp_out or args.preview:
        from ..encoder.camera_fdp import camera_fdp, write_camera_fdp

        fdp = camera_fdp(result.neutral, result.texture.image, result.texture.landmarks, result.size, args.video)
        if args.fdp_out:
            paths = write_camera_fdp(fdp, args.fdp_out)
            tell(f"mpeg4face track: wrote the FDP {paths[0]} ({len(fdp.points)} feature points, the photo from "
                 f"frame {result.texture.frame}, a {len(fdp.calibration.positions)}-point calibration mesh) with "
                 f"{os.path.basename(paths[1])} and {os.path.basename(paths[2])}")
    if args.preview:
        _write_preview(args.preview, args.video, result, fdp)
        tell(f"mpeg4face track: wrote the preview {args.preview}")
    return EXIT_OK


def _progress(done: int, total: int | None) -> None:
    if not sys.stderr.isatty() or done % 10:
        return
    sys.stderr.write(f"\rtracking: frame {done}" + (f"/{total}" if total else ""))
    if total and done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _write_preview(path: str, video_path: str, result, fdp) -> None:
    """The video (landmarks drawn: feature points red, the rest green) beside the head
    personalised by the camera FDP, moving with the tracked FAPs."""
    import numpy as np

    from ..decoder.face.head import load_generic_head
    from ..decoder.face.rig import FaceRig, generic_rig
    from ..decoder.personalise.pipeline import personalise
    from ..decoder.session import PoseSource
    from ..encoder.tracker import VideoSource
    from ..encoder.tracking import landmark_map
    from ..render.offscreen import OffscreenRenderer
    from ..render.scene import EyeState
    from ..render.video import VideoWriter

    head = personalise(load_generic_head(), fdp).head
    rig = FaceRig(head, template=generic_rig())
    poses = PoseSource(result.sequence, rig)
    w, h = result.size
    side = h - (h % 2)
    out_w = (w + side) - ((w + side) % 2)
    renderer = OffscreenRenderer((side, side), samples=0, head=head)
    camera = renderer.camera("front")
    fp_marks = {int(i) for i in landmark_map().landmarks}
    with VideoSource(video_path) as video, VideoWriter(path, (out_w, side), result.fps) as writer:
        for i, rgb in enumerate(video.frames()):
            if i >= len(result.found):
                break
            frame = np.zeros((side, out_w, 3), np.uint8)
            img = rgb[:side].copy()
            if result.found[i]:
                lm = result.landmarks[i]
                xs = np.clip((lm[:, 0] * w).astype(int), 0, w - 1)
                ys = np.clip((lm[:, 1] * h).astype(int), 0, side - 1)
                for j, (x, y) in enumerate(zip(xs, ys)):
                    colour = (255, 40, 40) if j in fp_marks else (40, 220, 90)
                    r = 2 if j in fp_marks else 1
                    img[max(y - r, 0):y + r, max(x - r, 0):x + r] = colour
            frame[:, :min(w, out_w)] = img[:, :min(w, out_w)]
            pose = poses.pose(i)
            face = renderer.render(positions=pose.positions, camera=camera, eyes=EyeState(*pose.pupil_scale))
            frame[:, w:w + side] = face[:, :max(0, min(side, out_w - w))]
            writer.write(frame)
