"""Drawing remote participants into a host application's own moderngl context.

    from mpeg4face.render.embed import ParticipantRenderer
    faces = ParticipantRenderer(ctx)                 # the host's context
    ...
    view = receiver.view("alice")                    # decoder.receiver.Receiver
    if view is not None:
        faces.draw(view, (x, y, w, h))               # into the bound framebuffer, that viewport

The host's framebuffer needs a depth buffer; the viewport's depth is cleared before the
head is drawn (nothing outside the viewport is touched).  One :class:`HeadScene` is kept
per participant head (GPU buffers, texture atlas) and rebuilt only when the head
changes (a participant's personalised head replacing the stand-in); each draw uploads
the new pose only when the frame changed.
"""
from __future__ import annotations

import moderngl

from ..decoder.face.proxies import Look
from .camera import Camera, frame_head
from .scene import EyeState, HeadScene

__all__ = ["ParticipantRenderer"]


class ParticipantRenderer:
    def __init__(self, ctx: moderngl.Context):
        self.ctx = ctx
        self._scenes: dict[str, tuple] = {}          # name -> (head key, scene, camera, last frame key)

    def scene(self, view) -> tuple[HeadScene, Camera]:
        got = self._scenes.get(view.name)
        if got is None or got[0] != view.key:
            if got is not None:
                got[1].release()
            # each participant wears the hair their FDP chose (the default look otherwise)
            scene = HeadScene(self.ctx, view.head, getattr(view.head, "look", None) or Look())
            got = [view.key, scene, frame_head(view.head.positions, "front"), None]
            self._scenes[view.name] = got
        return got[1], got[2]

    def draw(self, view, viewport: tuple[int, int, int, int], camera: Camera | None = None,
             backdrop: bool = True, framebuffer: moderngl.Framebuffer | None = None, clear: bool = True,
             fringe: bool = True) -> None:
        """Draw ``view`` (a :class:`~mpeg4face.decoder.receiver.ParticipantView`) into
        ``framebuffer`` (default: the bound one) at ``viewport`` = (x, y, width,
        height) pixels from the bottom-left; ``camera`` defaults to a front view framing
        the participant's head.  ``clear=False``: the caller has cleared the viewport's
        depth (with the backdrop, every pixel of the viewport is drawn anyway).
        ``fringe=False``: without multisampling, the hair without its soft fringe
        (cheaper; for pictures drawn small)."""
        scene, home = self.scene(view)
        entry = self._scenes[view.name]
        pose_key = (view.frame, id(view.pose))
        if entry[3] != pose_key:
            scene.set_positions(view.pose.positions)
            entry[3] = pose_key
        fbo = framebuffer or self.ctx.fbo
        fbo.use()
        x, y, w, h = (int(v) for v in viewport)
        if clear:
            fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0, viewport=(x, y, w, h))
        scene.draw(camera or home, (w, h), EyeState(*view.pose.pupil_scale), backdrop=backdrop, origin=(x, y),
                   fringe=fringe)

    def has_scene(self, view) -> bool:
        """Whether ``view``'s head is ready here (else the next draw builds its GL objects)."""
        got = self._scenes.get(view.name)
        return got is not None and got[0] == view.key

    def names(self) -> list[str]:
        """The participants that have GPU resources here."""
        return list(self._scenes)

    def forget(self, name: str) -> None:
        got = self._scenes.pop(name, None)
        if got is not None:
            got[1].release()

    def release(self) -> None:
        for name in list(self._scenes):
            self.forget(name)
