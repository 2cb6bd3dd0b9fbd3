"""A minimal host application that embeds mpeg4face: its own glfw window and moderngl
context, its own drawing (a slowly changing backdrop and a spinning square), and a
remote participant of a call drawn in the bottom-right corner.

    python samples/embed_glfw.py ws://127.0.0.1:8765/ROOM [--from NAME] [--exit-after S] [--screenshot PNG]

Everything mpeg4face-specific is the dozen lines marked "mpeg4face": a Receiver fed from
a network thread, and a ParticipantRenderer drawing into the host's viewport.
"""
from __future__ import annotations

import argparse
import asyncio
import math
import os
import sys
import threading
import time

import glfw
import moderngl
import numpy as np

from mpeg4face.decoder.receiver import Receiver                    # mpeg4face
from mpeg4face.net.client import CallClient, Endpoint              # mpeg4face
from mpeg4face.render.embed import ParticipantRenderer             # mpeg4face

HOST_VERTEX = """
#version 330
uniform float u_angle;
in vec2 in_pos;
void main() {
    float c = cos(u_angle), s = sin(u_angle);
    gl_Position = vec4(mat2(c, s, -s, c) * in_pos * 0.35 - vec2(0.35, 0.0), 0.0, 1.0);
}
"""
HOST_FRAGMENT = """
#version 330
out vec4 colour;
void main() { colour = vec4(0.95, 0.65, 0.2, 1.0); }
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("url", help="ws://HOST:PORT/ROOM")
    ap.add_argument("--from", dest="source", help="the participant to show (default: the first)")
    ap.add_argument("--token", default=os.environ.get("MPEG4FACE_TOKEN"),
                    help="the room server's token (default: $MPEG4FACE_TOKEN)")
    ap.add_argument("--exit-after", type=float)
    ap.add_argument("--screenshot")
    args = ap.parse_args(argv)

    # the host's window and context (with a depth buffer, which the face needs)
    if not glfw.init():
        print("embed_glfw: no display", file=sys.stderr)
        return 2
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
    glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
    glfw.window_hint(glfw.DEPTH_BITS, 24)
    window = glfw.create_window(800, 600, "host application (embedding mpeg4face)", None, None)
    glfw.make_context_current(window)
    ctx = moderngl.create_context()
    prog = ctx.program(vertex_shader=HOST_VERTEX, fragment_shader=HOST_FRAGMENT)
    square = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], "f4").tobytes())
    vao = ctx.vertex_array(prog, [(square, "2f", "in_pos")])

    # mpeg4face: a receiver fed by a call client on a network thread
    receiver = Receiver()
    loop = asyncio.new_event_loop()
    threading.Thread(target=loop.run_forever, daemon=True).start()
    client = CallClient(Endpoint.parse(args.url, need_name=False), token=args.token, on_message=receiver.feed)
    task = asyncio.run_coroutine_threadsafe(client.run(), loop)
    faces = ParticipantRenderer(ctx)

    start = time.perf_counter()
    shown = None
    while not glfw.window_should_close(window):
        glfw.poll_events()
        t = time.perf_counter() - start
        w, h = glfw.get_framebuffer_size(window)
        ctx.screen.use()
        ctx.viewport = (0, 0, w, h)
        ctx.clear(0.15 + 0.1 * math.sin(t), 0.2, 0.3, 1.0, depth=1.0)
        prog["u_angle"].value = t
        vao.render(moderngl.TRIANGLE_STRIP)
        # mpeg4face: the remote participant in the bottom-right quarter
        names = receiver.names()
        name = args.source or (names[0] if names else None)
        view = receiver.view(name) if name else None
        if view is not None:
            faces.draw(view, (w // 2, 0, w // 2, h // 2), framebuffer=ctx.screen)
            shown = view.frame
        if args.screenshot and args.exit_after and t >= args.exit_after:
            from PIL import Image

            data = ctx.screen.read(components=3, alignment=1)
            Image.frombytes("RGB", (w, h), data).transpose(Image.FLIP_TOP_BOTTOM).save(args.screenshot)
        glfw.swap_buffers(window)
        if args.exit_after and t >= args.exit_after:
            break
        time.sleep(1 / 60)
    print(f"embed_glfw: showed {name or 'nobody'} (frame {shown})", file=sys.stderr)
    loop.call_soon_threadsafe(client.stop)
    try:
        task.result(timeout=3)
    except Exception:  # noqa: BLE001 - closing
        pass
    faces.release()
    receiver.close()
    glfw.terminate()
    return 0


if __name__ == "__main__":
    sys.exit(main())
