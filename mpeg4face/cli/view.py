"""The commands that show the head: ``render`` (PNG, all frames, MP4), ``play`` (a window),
``export`` (OBJ + JSON), ``model`` (facts and the feature-point sheet) and ``gallery``
(every viseme and expression)."""
from __future__ import annotations

import argparse
import json
import os
import sys

from .common import (
    EXIT_OK,
    VIEW_NAMES,
    add_fdp,
    add_look,
    add_size,
    add_stream_options,
    check_frame,
    check_look,
    check_output,
    check_output_name,
    check_png_name,
    check_utf8_name,
    frame_values,
    head_and_rig,
    load_fap,
    look_for,
    name_bytes,
    stream_values,
    tell,
)


def add_commands(sub) -> None:
    """Add this group's subcommands to the ``mpeg4face`` parser's subparsers."""
    p = sub.add_parser("render", help="render the head (neutral or a FAP frame) to PNG (headless, EGL)",
                       description="Render the head headless (EGL) and write PNGs atomically: the neutral "
                       "face, one frame of a .fap stream (--fap F --frame N), or every frame "
                       "(--fap F --all-frames --out-dir DIR, numbered frame_00000.png ...).")
    p.add_argument("--out", metavar="FILE.png", help="output PNG file (one frame)")
    p.add_argument("--fap", metavar="FILE.fap", help="FAP stream to animate the head with")
    p.add_argument("--fba", dest="fap", metavar="FILE.fba", help="the same from a binary FBA bitstream "
                   "(mpeg4face encode); --fap also recognises one by its start code")
    add_stream_options(p)
    add_fdp(p)
    add_look(p)
    p.add_argument("--frame", type=int, default=0, metavar="N",
                   help="frame of the FAP stream to render (0 = the first frame of the file; default 0)")
    p.add_argument("--all-frames", action="store_true", help="render every frame of --fap into --out-dir")
    p.add_argument("--out-dir", metavar="DIR", help="folder for --all-frames (created if missing)")
    p.add_argument("--video", metavar="OUT.mp4", help="render every frame of --fap into an H.264 MP4 "
                   "at the stream's frame rate")
    p.add_argument("--audio", metavar="A.wav", help="WAV to mux into --video")
    add_size(p, "512x512")
    p.add_argument("--view", default="front", choices=VIEW_NAMES,
                   help="camera preset: front, left (the face's own left side), right, three-quarter (default front)")
    p.add_argument("--samples", type=int, default=4, choices=(0, 2, 4, 8),
                   help="multisampling samples per pixel (default 4; 0 = off, the fastest video export)")
    p.set_defaults(func=cmd_render)

    from ..render.controls import KEYS_HELP

    p = sub.add_parser("play", help="play a FAP session in a window, in real time",
                       description="Play a FAP stream on the head in a window (glfw, OpenGL 3.3 core, 4x "
                       "multisampled) at the stream's frame rate, on the wall clock or on the audio clock "
                       "when --audio plays. Frames are dropped or held to keep time, never played slow.",
                       epilog=KEYS_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fap", metavar="FILE.fap", help="FAP stream to play")
    p.add_argument("--fba", dest="fap", metavar="FILE.fba", help="the same from a binary FBA bitstream "
                   "(mpeg4face encode); --fap also recognises one by its start code")
    add_stream_options(p, idle=True)
    add_fdp(p)
    add_look(p)
    p.add_argument("--audio", metavar="A.wav", help="WAV to play in sync (the FAP clock follows it)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="playback speed (0.25..4; default 1)")
    add_size(p, "800x800")
    p.add_argument("--samples", type=int, default=4, choices=(0, 2, 4, 8), help="multisampling (default 4)")
    p.add_argument("--view", default="front", choices=VIEW_NAMES, help="initial camera (default front)")
    p.add_argument("--no-overlay", action="store_true", help="start with the overlay hidden (f toggles it)")
    p.add_argument("--turntable", type=float, default=0.0, metavar="DEG_PER_S",
                   help="orbit the camera around the head continuously (degrees per second)")
    p.add_argument("--exit-after", type=float, metavar="SECONDS", help="quit after this many seconds")
    p.add_argument("--screenshot", metavar="FILE.png", help="write the last frame as PNG at exit")
    p.add_argument("--status-file", metavar="FILE.json", help="write the player's final state as JSON at exit")
    p.set_defaults(func=cmd_play, _needs_fap=True)

    p = sub.add_parser("export", help="write the (deformed) head as OBJ, and its feature points as JSON; or "
                       "the head as an MPEG-4 FDP with Face Animation Tables",
                       description="Write the head mesh, neutral or deformed by one FAP frame, as a Wavefront "
                       "OBJ with one group per part (skin, eye_l, eye_r, teeth_upper, teeth_lower, tongue), "
                       "and optionally the feature points after deformation and the FAPUs as JSON.  With "
                       "--fdp-out, write the (personalised) head as a complete FDP: feature points, the mesh "
                       "and its texture as faceSceneGraph, Face Animation Tables sampled from the project's "
                       "rig and a FIT of its default interpolation rules, so that any player with FAT support "
                       "animates it as this one does.  A glTF (--out HEAD.glb) carries the hair, eyebrows and eyelashes "
                       "too (--hair, --hair-color, --bald, or the FDP's look), with the head's morph targets.")
    p.add_argument("--fap", metavar="FILE.fap", help="FAP stream to deform the head with")
    p.add_argument("--fba", dest="fap", metavar="FILE.fba", help="the same from a binary FBA bitstream "
                   "(mpeg4face encode); --fap also recognises one by its start code")
    add_stream_options(p, idle=None)
    add_fdp(p)
    p.add_argument("--frame", type=int, default=0, metavar="N", help="frame of --fap (0 = the first; default 0)")
    p.add_argument("--out", metavar="MESH.obj", help="output OBJ file")
    p.add_argument("--fp-json", metavar="FP.json", help='also write {"feature_points": {...}, "fapu": {...}}')
    p.add_argument("--fdp-out", metavar="FACE.wrl", help="write the neutral head as an MPEG-4 FDP (VRML text) with "
                   "Face Animation Tables and a FIT; a textured head's atlas goes next to it as <stem>.png")
    p.add_argument("--fdp-tolerance", type=float, default=None, metavar="PERCENT",
                   help="--fdp-out: the tables' sampling error bound, %% of the head's height (default 0.02)")
    add_look(p)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("model", help="describe the generic head; draw its feature points",
                       description="Print facts about the generic head, as text or JSON (--json), "
                       "and/or render a labelled feature-point sheet (--overlay).")
    p.add_argument("--json", action="store_true", help="print one JSON object (vertices, triangles, parts, "
                   "feature_points, fapu0, fapu, units)")
    add_fdp(p)
    p.add_argument("--overlay", metavar="FILE.png", help="write a PNG with every feature point drawn and "
                   "labelled: front, left profile, mouth and eye close-ups")
    add_size(p, "900x900")
    p.set_defaults(func=cmd_model)

    p = sub.add_parser("gallery", help="render every viseme and expression as a labelled contact sheet",
                       description="Render the 15 visemes (0 = none) and 7 expressions (0 = neutral, the "
                       "others at full intensity) of the head into one labelled PNG.")
    p.add_argument("--out", required=True, metavar="SHEET.png", help="output PNG")
    add_fdp(p)
    p.add_argument("--tile", type=int, default=192, metavar="PX", help="tile size in pixels (default 192)")
    p.add_argument("--identities", nargs="*", metavar="FDP", default=None,
                   help="instead: one sheet of heads, front and three-quarter, each with a hair choice (the FDP's "
                   "look, else the cuts in turn): the generic head and the FDPs given (default: the bundled "
                   "samples/*.json and *.wrl)")
    p.set_defaults(func=cmd_gallery)


def cmd_render(args) -> int:
    import os

    from ..decoder.atomic import OutputSet, check_folder_writable, check_writable
    from ..decoder.errors import InputError, OutputError
    from ..render.image_io import save_png
    from ..render.offscreen import OffscreenRenderer, parse_size

    size = parse_size(args.size)
    check_look(args)
    if args.video:
        return _render_video(args, size)
    if args.audio:
        raise InputError("--audio goes with --video (or with play)", "render")
    if args.all_frames:
        if not args.fap:
            raise InputError("--all-frames needs --fap", "render")
        if not args.out_dir or args.out:
            raise InputError("--all-frames writes into --out-dir (and takes no --out)", "render")
        parent = os.path.dirname(os.path.abspath(args.out_dir))
        if not os.path.isdir(parent):
            raise OutputError(f"{args.out_dir}: folder {parent} does not exist")
        if os.path.exists(args.out_dir) and not os.path.isdir(args.out_dir):
            raise OutputError(f"{args.out_dir}: exists and is not a folder")
        check_folder_writable(args.out_dir if os.path.isdir(args.out_dir) else parent, args.out_dir)
    else:
        if not args.out:
            raise InputError("give --out FILE.png (or --all-frames --out-dir DIR)", "render")
        if args.out_dir:
            raise InputError("--out-dir goes with --all-frames", "render")
        check_png_name(args.out, "--out")
        check_writable(args.out)
    rig = None
    if args.fap:
        seq = load_fap(args.fap)
        if not args.all_frames:
            check_frame(seq, args.frame, args.fap)           # a bad --frame fails before the head is built
        head, rig = head_and_rig(args)
        if args.all_frames:
            if len(seq) == 0:
                raise InputError("the FAP stream has no frames", args.fap)
            values = stream_values(seq, args, rig)
        else:
            values = frame_values(seq, args.frame, args.fap, args, rig)[None]
    else:
        head, _ = head_and_rig(args, need_rig=False)
    renderer = OffscreenRenderer(size, samples=args.samples, head=head, look=look_for(args, head))
    camera = renderer.camera(args.view)
    # every frame is written beside its name and put in place at the end: a command that
    # fails (a pose that is not finite, a full disk) leaves nothing, not even the folder
    with OutputSet() as out:
        if rig is None:
            save_png(out.path(args.out), renderer.render(camera=camera))
            return EXIT_OK
        if args.all_frames:
            out.folder(args.out_dir)
        for i, img in enumerate(renderer.render_values(values, rig, camera)):
            save_png(out.path(os.path.join(args.out_dir, f"frame_{i:05d}.png") if args.all_frames else args.out), img)
    if args.all_frames:
        print(f"mpeg4face: wrote {len(values)} frames to {args.out_dir}", file=sys.stderr)
    return EXIT_OK


def _progress(done: int, total: int, started: float) -> None:
    """A progress bar on a terminal (stderr); nothing when stderr is not a TTY."""
    import time

    if not sys.stderr.isatty():
        return
    width = 30
    filled = int(width * done / max(total, 1))
    rate = done / max(time.perf_counter() - started, 1e-9)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} frames  {rate:5.1f} frames/s")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _render_video(args, size) -> int:
    import time

    from ..audio import read_wav
    from ..decoder.atomic import check_writable
    from ..decoder.errors import InputError
    from ..decoder.session import Playback, PlaybackClock, PoseSource
    from ..render.offscreen import OffscreenRenderer
    from ..render.scene import EyeState
    from ..render.video import VideoWriter, ffmpeg_executable

    if not args.fap:
        raise InputError("--video needs --fap", "render")
    if args.out or args.all_frames or args.out_dir:
        raise InputError("--video writes one file: no --out, --all-frames or --out-dir with it", "render")
    if not args.video.lower().endswith(".mp4"):
        raise InputError(f"{args.video!r}: the video is written as MP4 (use a .mp4 name)", "--video")
    check_writable(args.video)
    if size[0] % 2 or size[1] % 2:
        raise InputError(f"video size {size[0]}x{size[1]} must be even in both directions", "--size")
    ffmpeg_executable()
    if args.audio:
        read_wav(args.audio)                 # validate before the long work
    seq = load_fap(args.fap)
    if len(seq) == 0:
        raise InputError("the FAP stream has no frames", args.fap)
    head, rig = head_and_rig(args)
    poses = PoseSource(seq, rig, values=stream_values(seq, args, rig))
    playback = Playback.for_sequence(seq, PlaybackClock())
    n = int(seq.frame_numbers[-1] - seq.frame_numbers[0]) + 1      # one video frame per stream tick
    from ..decoder.limits import MAX_STREAM_FRAMES

    if n > MAX_STREAM_FRAMES:
        raise InputError(f"the stream spans {n:,} frames ({n / seq.fps / 3600:.1f} hours); a video is at most "
                         f"{MAX_STREAM_FRAMES:,} frames", args.fap)
    renderer = OffscreenRenderer(size, samples=args.samples, head=head, look=look_for(args, head))
    camera = renderer.camera(args.view)
    started = time.perf_counter()
    with VideoWriter(args.video, size, seq.fps, audio=args.audio) as video:
        for i in range(n):
            pose = poses.pose(playback.due(i / seq.fps))
            video.write(renderer.render(positions=pose.positions, camera=camera, eyes=EyeState(*pose.pupil_scale)))
            _progress(i + 1, n, started)
    seconds = time.perf_counter() - started
    print(f"mpeg4face: wrote {args.video}: {n} frames at {seq.fps:g} fps in {seconds:.1f} s "
          f"({n / seq.fps / max(seconds, 1e-9):.1f}x real time)", file=sys.stderr)
    return EXIT_OK


def cmd_play(args) -> int:
    from ..audio import open_output, read_wav
    from ..decoder.atomic import check_writable
    from ..decoder.errors import InputError
    from ..decoder.session import Playback, PlaybackClock, PoseSource
    from ..render.offscreen import parse_size

    size = parse_size(args.size)
    if not 0.25 <= args.speed <= 4.0:
        raise InputError(f"speed {args.speed:g} is out of range (0.25..4)", "--speed")
    if args.exit_after is not None and not args.exit_after > 0:
        raise InputError("--exit-after must be a positive number of seconds", "--exit-after")
    for path in (args.screenshot, args.status_file):
        if path:
            check_writable(path)
    if args.screenshot:
        check_png_name(args.screenshot, "--screenshot")
    check_look(args)
    wav = read_wav(args.audio) if args.audio else None
    seq = load_fap(args.fap)
    if len(seq) == 0:
        raise InputError("the FAP stream has no frames", args.fap)
    head, rig = head_and_rig(args)
    clock = PlaybackClock(speed=args.speed)
    output = None
    if wav is not None:
        output, why = open_output(wav)
        if output is None:
            print(f"mpeg4face: {why}: playing silently on the wall clock", file=sys.stderr)
        else:
            clock.external = output
    from ..render.window import PlayerWindow

    window = PlayerWindow(head, size, samples=args.samples, view=args.view,
                          title=f"mpeg4face - {args.fap}", look=look_for(args, head))
    window.hud_visible = not args.no_overlay
    try:
        window.run(Playback.for_sequence(seq, clock, loop=args.loop),
                   PoseSource(seq, rig, values=stream_values(seq, args, rig)),
                   exit_after=args.exit_after, screenshot=args.screenshot, status_file=args.status_file,
                   turntable=args.turntable)
    finally:
        window.close()
        if output is not None:
            output.close()
    return EXIT_OK


def cmd_export(args) -> int:
    import numpy as np

    from ..decoder.atomic import OutputSet, check_writable
    from ..decoder.errors import InputError

    # every option and input is checked before the long work, and every output is
    # written beside its name and put in place only when all of them are complete
    if not args.out and not args.fdp_out:
        raise InputError("name an output: --out MESH.obj|HEAD.glb|HEAD.gltf and/or --fdp-out FACE.wrl", "export")
    gltf = bool(args.out) and args.out.lower().endswith((".glb", ".gltf"))
    if args.out and not gltf and not args.out.lower().endswith(".obj"):
        raise InputError(f"{args.out!r}: the mesh is written as OBJ, or as glTF 2.0 (.glb, .gltf)", "--out")
    if args.out:
        check_writable(args.out)
        if not gltf:                            # a textured head's OBJ names its MTL, the MTL its PNG
            check_output_name(args.out, "--out", "the OBJ names its material file after it")
            stem = os.path.splitext(args.out)[0]
            check_writable(stem + ".png")
            check_writable(stem + ".mtl")
    if args.fp_json:
        check_writable(args.fp_json)
    if args.fdp_out:
        check_output(args.fdp_out, ".wrl", "an FDP", "--fdp-out")
        check_utf8_name(args.fdp_out, "--fdp-out", "the FDP names its texture after it")
        check_writable(os.path.splitext(args.fdp_out)[0] + ".png")
        tol = args.fdp_tolerance
        if tol is not None and not (np.isfinite(tol) and 0.0001 <= tol <= 10):
            raise InputError(f"--fdp-tolerance {tol:g}: give 0.0001 .. 10 (%% of the head's height)", "--fdp-tolerance")
    check_look(args)
    seq = None
    if args.fap:
        seq = load_fap(args.fap)
        if gltf:
            if len(seq) == 0:
                raise InputError("the FAP stream has no frames", args.fap)
        elif args.out:
            check_frame(seq, args.frame, args.fap)          # a bad --frame fails before the head is built
    head, rig = head_and_rig(args, need_rig=bool(args.fap or args.fdp_out or gltf))
    said = []                                  # what was written, said once all of it is in place
    with OutputSet() as out:
        if args.fdp_out:
            said.append(_export_fdp(args, head, rig, out))
        if gltf:
            said.append(_export_gltf(args, head, rig, seq, out))
        elif args.out:
            _export_obj(args, head, rig, seq, out)
    for line in said:
        tell(line)
    return EXIT_OK


def _export_obj(args, head, rig, seq, out) -> None:
    import numpy as np

    from ..decoder.errors import printable
    from ..decoder.face.head import PART_NAMES
    from ..decoder.fdp.obj import ObjTexture, format_mtl, format_obj

    positions = head.positions
    # (the input names in the comment escaped: UTF-8 text whatever the names are)
    what = f"head personalised by {printable(args.fdp)}" if args.fdp else "generic head (CC0 MakeHuman)"
    note = f"mpeg4face {what}, neutral"
    if seq is not None:
        positions = rig.pose(frame_values(seq, args.frame, args.fap, args, rig)).positions
        note = f"mpeg4face {what}, frame {args.frame} of {printable(args.fap)}"
    note += "\nunits: " + head.units + "; axes: +y up, +z out of the face, +x the face's left"
    groups = {p: head.part_ranges[p] for p in PART_NAMES}
    texture = None
    if head.texture is not None:
        # the texture atlas and its material next to the OBJ: <stem>.png, <stem>.mtl,
        # named by the bytes of their file names (which need not be UTF-8)
        from ..render.image_io import save_png

        stem = os.path.splitext(args.out)[0]
        png, mtl = stem + ".png", stem + ".mtl"
        tex = head.texture
        uv = np.c_[tex.uv[:, 0], 1.0 - tex.uv[:, 1]]
        save_png(out.path(png), tex.atlas)
        with out.open(mtl, "wb") as fh:
            fh.write(name_bytes(format_mtl("face", os.path.basename(png))))
        texture = ObjTexture(uv, tex.triangles, os.path.basename(mtl))
    with out.open(args.out, "wb") as fh:
        fh.write(name_bytes(format_obj(positions, head.triangles, groups, note, texture)))
    if args.fp_json:
        fp = head.feature_points.as_dict(positions)
        doc = {"feature_points": {k: [round(float(c), 6) for c in v] for k, v in fp.items()},
               "fapu": {k: (v if k == "AU" else round(v, 9)) for k, v in head.fapu.units().items()}}
        with out.open(args.fp_json, "w") as fh:
            json.dump(doc, fh, indent=1)
            fh.write("\n")


def _export_gltf(args, head, rig, seq, out) -> str:
    from ..decoder.errors import InputError
    from ..decoder.face.rig import FaceRig
    from ..gltf_export import build_gltf, gltf_bytes

    if not isinstance(rig, FaceRig):
        raise InputError(f"{args.fdp}: a substitute model has no FAP rig of this project to export as glTF",
                         "--out")
    values, fps = None, 25.0
    if seq is not None:
        values, fps = stream_values(seq, args, rig)[:, :68], seq.fps
    look = look_for(args, head)                         # the glTF carries the hair, brows and lashes
    doc = build_gltf(head, rig, values, fps, look=look)
    data = gltf_bytes(doc, binary=args.out.lower().endswith(".glb"))
    with out.open(args.out, "wb") as fh:
        fh.write(data)
    prim = doc.meshes[0].primitives[0]
    return (f"mpeg4face: wrote {args.out} ({len(data) / 1e6:.1f} MB: {len(prim.targets)} morph "
            f"targets, {len(doc.skins[0].joints)} joints"
            + (f", an animation of {len(values)} frames" if values is not None else "") + ")")


def _export_fdp(args, head, rig, out) -> str:
    import numpy as np

    from ..decoder.errors import InputError
    from ..decoder.face.rig import FaceRig
    from ..decoder.personalise.fdp_export import export_fdp

    if not isinstance(rig, FaceRig):
        raise InputError(f"{args.fdp}: a substitute model is already an FDP with its own tables; --fdp-out writes "
                         "the project's head (generic or personalised)", "--fdp-out")
    stem = os.path.splitext(args.fdp_out)[0]
    image = os.path.basename(stem) + ".png"
    height = float(np.ptp(head.positions[:, 1]))
    tol = None if args.fdp_tolerance is None else args.fdp_tolerance / 100 * height
    result = export_fdp(head, rig, image, tol)
    if result.images:
        from ..render.image_io import save_png

        save_png(out.path(stem + ".png"), result.images[image])
    data = result.text.encode("utf-8")
    with out.open(args.fdp_out, "wb") as fh:
        fh.write(data)
    return (f"mpeg4face: wrote {args.fdp_out} ({len(data) / 1e6:.1f} MB: {result.n_tables} Face Animation "
            f"Tables, {result.n_displacements:,} displacements, each within "
            f"{result.tolerance / height * 100:.3g} % of the head's height of the rig for its FAP alone; the FIT "
            "of the default interpolation rules)" + (f" and {stem}.png" if result.images else ""))


def model_summary(head=None) -> dict:
    """The ``model --json`` object (of the generic head, or of ``head``)."""
    from ..decoder.face.head import PART_NAMES, load_generic_head

    head = head or load_generic_head()
    fapu = head.fapu
    return {
        "vertices": int(head.n_vertices),
        "triangles": len(head.triangles),
        "parts": {p: int(head.part_ranges[p][1] - head.part_ranges[p][0]) for p in PART_NAMES},
        "feature_points": {k: [round(float(c), 6) for c in v] for k, v in head.feature_point_positions().items()},
        "fapu0": {k: round(v, 6) for k, v in fapu.reference().items()},
        "fapu": {k: (v if k == "AU" else round(v, 9)) for k, v in fapu.units().items()},
        "units": head.units,
    }


def cmd_model(args) -> int:
    from ..decoder.atomic import OutputSet, check_writable
    from ..decoder.face.rig import check_pose

    if args.overlay:
        from ..render.offscreen import parse_size

        size = parse_size(args.size)
        check_png_name(args.overlay, "--overlay")
        check_writable(args.overlay)
    head, _ = head_and_rig(args, need_rig=False)
    check_pose(head.positions, args.fdp or "the generic head")      # what is drawn or printed is finite
    summary = model_summary(head)
    if args.overlay:
        from ..render.image_io import save_png
        from ..render.offscreen import OffscreenRenderer
        from ..render.overlay import feature_point_sheet

        with OutputSet() as out:
            save_png(out.path(args.overlay), feature_point_sheet(OffscreenRenderer(size, head=head)))
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    elif not args.overlay:
        print(f"{'personalised' if args.fdp else 'generic'} head: {summary['vertices']} vertices, {summary['triangles']} triangles; units: {summary['units']}")
        for name, count in summary["parts"].items():
            print(f"  {name:12s} {count:6d} vertices")
        print("FAPU reference distances (model units): " +
              ", ".join(f"{k}={v:.4f}" for k, v in summary["fapu0"].items()))
        print(f"{len(summary['feature_points'])} feature points; --json prints them, --overlay FILE.png draws them")
    return EXIT_OK


def cmd_gallery(args) -> int:
    from ..decoder.errors import InputError
    from ..render.gallery import render_gallery
    from ..render.image_io import save_png

    check_png_name(args.out, "--out")
    if not 64 <= args.tile <= 1024:
        raise InputError(f"tile size {args.tile} is out of range 64..1024", "--tile")
    from ..decoder.atomic import check_writable

    check_writable(args.out)
    from ..decoder.atomic import OutputSet

    if args.identities is not None:
        sheet = _identity_sheet(args)
    else:
        _, rig = head_and_rig(args)
        sheet = render_gallery(rig, tile=args.tile)
    with OutputSet() as out:
        save_png(out.path(args.out), sheet)
    return EXIT_OK


#: looks given in turn to the identities whose FDP chooses none
SHEET_LOOKS = ({"hair": "short02"}, {"hair": "bob01", "hair_color": "#5a3b22"},
               {"hair": "ponytail01", "hair_color": "#2a1d14"}, {"hair": "afro01", "hair_color": "#1c1410"},
               {"hair": "short04", "hair_color": "#8a6a48"})


def _identity_sheet(args):
    import glob
    import os

    from ..decoder.errors import InputError
    from ..decoder.face.head import load_generic_head
    from ..decoder.face.proxies import look_from_spec
    from ..decoder.fdp.definition import read_fdp
    from ..decoder.personalise.pipeline import personalise
    from ..render.gallery import render_identity_sheet

    paths = list(args.identities)
    if not paths:
        here = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "samples")
        paths = sorted(glob.glob(os.path.join(here, "*.json")) + glob.glob(os.path.join(here, "*.wrl")))
        if not paths:
            raise InputError("no bundled samples here: name the FDPs (gallery --identities A.json B.wrl ...)",
                             "--identities")
    generic = load_generic_head()
    items = [("generic head", generic, look_from_spec(SHEET_LOOKS[0]))]
    for k, path in enumerate(paths, start=1):
        fdp = read_fdp(path)
        if fdp.is_substitute:
            from ..decoder.personalise.substitute import substitute_model

            head = substitute_model(fdp, generic)[0]
        else:
            head = personalise(generic, fdp, prior=getattr(args, "prior", True)).head
        spec = dict(SHEET_LOOKS[k % len(SHEET_LOOKS)])
        if head.texture is not None and getattr(head.texture, "hair_color", None) is not None:
            spec.pop("hair_color", None)                 # a photo's own hair colour
        look = fdp.look or look_from_spec(spec)
        items.append((f"{os.path.basename(path)}: {look.hair or 'no hair'}", head, look))
    return render_identity_sheet(items, tile=args.tile)
