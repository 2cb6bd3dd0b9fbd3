"""The player's controls (text only: the command line shows it without opening GL)."""

KEYS_HELP = """keys:
  space        pause / resume
  left, right  step one frame back / forward (paused)
  home         restart
  + / -        faster / slower
  1 2 3 4      camera: front, left, right, three-quarter
  mouse drag   orbit;  scroll: zoom;  r: reset the camera
  s            save a screenshot (mpeg4face-YYYYmmdd-HHMMSS.png)
  f            show / hide the overlay (frame, time, stream fps, render fps, dropped frames)
  q, escape    quit"""
