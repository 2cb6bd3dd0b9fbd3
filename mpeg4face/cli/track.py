"""``track``: a video of a face -> a FAP stream (.fap), an FDP (JSON + photo + mesh) and a
side-by-side preview video.  Needs the ``track`` extra."""
from __future__ import annotations

import os
import sys

from .common import EXIT_OK, check_output, tell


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
    from ..decoder.atomic import OutputSet, check_writable
    from ..decoder.stream.fap_file import format_fap
    from ..encoder.track import camera_fdp_paths, parse_neutral_frames, stage_camera_fdp, track_video
    from ..encoder.tracker import require_tracking

    require_tracking("mpeg4face track")
    out = args.out or os.path.splitext(args.video)[0] + ".fap"
    check_output(out, ".fap", "the FAP stream", "--out")
    if args.fdp_out:
        check_output(args.fdp_out, ".json", "the FDP", "--fdp-out")
        for path in camera_fdp_paths(args.fdp_out)[1:]:        # its photo and mesh, beside it
            check_writable(path)
    if args.preview:
        check_output(args.preview, ".mp4", "the preview", "--preview")
        from ..render.video import ffmpeg_executable

        ffmpeg_executable()
    neutral = parse_neutral_frames(args.neutral_frames)
    result = track_video(args.video, neutral, smoothing=not args.no_smoothing, on_progress=_progress)
    for event in result.events:
        tell(f"mpeg4face track: {args.video}: {event}")
    frames = result.seconds["frames"]
    rate = frames / max(result.seconds["landmarks"] + result.seconds["faps"], 1e-9)
    n = result.neutral
    said = [f"mpeg4face track: wrote {out}: {frames} frames at {result.fps:g} fps, {int(result.found.sum())} with "
            f"a face; neutral from frames {n.frames[0]}..{n.frames[1] - 1} (scatter {n.spread:.4f} ES0); "
            f"{rate:.1f} frames/s"]
    # every output is written beside its name and put in place together at the end: one
    # that fails (a full disk, the preview's encoder) leaves none of them
    with OutputSet() as staged:
        with staged.open(out, "w") as fh:               # (an error names the output, not its stand-in)
            fh.write(format_fap(result.sequence))
        fdp = None
        if args.fdp_out or args.preview:
            from ..encoder.camera_fdp import camera_fdp

            fdp = camera_fdp(result.neutral, result.texture.image, result.texture.landmarks, result.size, args.video)
            if args.fdp_out:
                paths = stage_camera_fdp(fdp, args.fdp_out, staged)
                said.append(f"mpeg4face track: wrote the FDP {paths[0]} ({len(fdp.points)} feature points, the "
                            f"photo from frame {result.texture.frame}, a {len(fdp.calibration.positions)}-point "
                            f"calibration mesh) with {os.path.basename(paths[1])} and {os.path.basename(paths[2])}")
        if args.preview:
            _write_preview(staged.path(args.preview), args.video, result, fdp)
            said.append(f"mpeg4face track: wrote the preview {args.preview}")
    for line in said:
        tell(line)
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
    from ..decoder.stream.high_level import resolve_sequence
    from ..encoder.tracker import VideoSource
    from ..encoder.tracking import landmark_map
    from ..render.offscreen import OffscreenRenderer
    from ..render.video import VideoWriter

    head = personalise(load_generic_head(), fdp).head
    rig = FaceRig(head, template=generic_rig())
    w, h = result.size
    side = h - (h % 2)
    out_w = (w + side) - ((w + side) % 2)
    renderer = OffscreenRenderer((side, side), samples=0, head=head)
    faces = renderer.render_values(resolve_sequence(result.sequence, True), rig)
    fp_marks = landmark_map().landmarks
    others = np.setdiff1d(np.arange(len(result.landmarks[0])), fp_marks)
    with VideoSource(video_path) as video, VideoWriter(path, (out_w, side), result.fps) as writer:
        for i, (rgb, face) in enumerate(zip(video.frames(), faces)):
            frame = np.zeros((side, out_w, 3), np.uint8)
            img = rgb[:side].copy()
            if result.found[i]:
                lm = result.landmarks[i]
                xs = np.clip((lm[:, 0] * w).astype(int), 0, w - 1)
                ys = np.clip((lm[:, 1] * h).astype(int), 0, side - 1)
                for marks, colour, r in ((others, (40, 220, 90), 1), (fp_marks, (255, 40, 40), 2)):
                    for dy in range(-r, r):
                        for dx in range(-r, r):
                            img[np.clip(ys[marks] + dy, 0, side - 1), np.clip(xs[marks] + dx, 0, w - 1)] = colour
            frame[:, :min(w, out_w)] = img[:, :min(w, out_w)]
            frame[:, w:w + side] = face[:, :max(0, min(side, out_w - w))]
            writer.write(frame)
