"""Input limits: every bound on what the readers accept, in one place.

Inputs are hostile until read (files from anywhere, and later network messages).
Each reader refuses what lies beyond these bounds with a clear :class:`InputError`
naming the file and, where known, the position, before it spends the memory or time
that the input asks for.  The README's "Input limits" table lists them; change them
here, nowhere else.
"""
from __future__ import annotations

KiB = 1 << 10
MiB = 1 << 20

# ----------------------------------------------------------------- file sizes (bytes)
#: an ASCII ``.fap`` stream (an hour of every FAP at 25 fps is about 60 MB)
MAX_FAP_FILE_BYTES = 64 * MiB
#: a binary FBA stream (an hour at 3 kbit/s is 1.4 MB)
MAX_FBA_FILE_BYTES = 64 * MiB
#: an FDP file in any form (the FDP node may carry a calibration mesh in its scene graph)
MAX_FDP_FILE_BYTES = 32 * MiB
#: a calibration mesh (OBJ or VRML)
MAX_MESH_FILE_BYTES = 32 * MiB
#: an OBJ's material library
MAX_MTL_FILE_BYTES = 1 * MiB
#: a texture image file (compressed)
MAX_IMAGE_FILE_BYTES = 64 * MiB
#: a WAV file (an hour of 48 kHz stereo 16-bit PCM is 690 MB)
MAX_WAV_FILE_BYTES = 1024 * MiB

# ----------------------------------------------------------------- text structure
#: characters in one line of a line-based format (``.fap``, OBJ, MTL, feature-point text)
MAX_LINE_CHARS = 64 * KiB
#: characters of a text to speak (``say``; standard input is read no further)
MAX_SPEECH_CHARS = 20_000
#: nesting of VRML nodes and lists (also through USE), and of JSON arrays and objects
MAX_NESTING = 100
#: tokens of one VRML / BIFS-text document (the FDP node and its scene graph)
MAX_VRML_TOKENS = 4_000_000

# ----------------------------------------------------------------- meshes and images
#: vertices of a calibration mesh
MAX_MESH_VERTICES = 1_000_000
#: triangles of a calibration mesh, after USE instancing
MAX_MESH_TRIANGLES = 5_000_000
#: node instances visited while flattening a VRML scene graph (DEF/USE may share a node
#: many times; a doubling chain of depth 40 would be 2^40 instances)
MAX_VRML_INSTANCES = 100_000
#: the magnitude of a coordinate of a feature point or a mesh vertex (in any units: a
#: head in micrometres is 2e5); beyond it, squares and cross products lose all precision
MAX_COORDINATE = 1e12
#: the magnitude of a coordinate of a pose (model units): far beyond any real motion
#: (a head of MAX_COORDINATE moved by FAP values up to the table rig's clamp stays
#: within it) and far inside float32, whose largest value (3.4e38) even the squares of
#: such coordinates stay below; a rig that could reach beyond it is refused when built
MAX_POSE_COORDINATE = 1e18
#: lines of the feature-point text form (84 points, a header, Visage's lip-contour
#: sections: a few hundred)
MAX_TEXT_FDP_LINES = 100_000
#: comments, processing instructions and declarations looked at before an XML
#: document's root element (beyond them, any "<xfdp" tells an Xface FDP)
MAX_XML_PROLOG_ITEMS = 1_000
#: Face Animation Tables of one FDP (68 FAPs, 14 visemes, 6 expressions: 86 is enough)
MAX_FAT_TABLES = 1_000
#: displacement vectors in all of an FDP's Face Animation Tables (every FAP moving
#: every vertex of a 10,000-vertex face over 4 intervals is 2.7 million)
MAX_FAT_DISPLACEMENTS = 4_000_000
#: intervals in all of an FDP's FaceDefMesh nodes
MAX_FAT_INTERVALS = 1_000_000
#: polynomial terms in a Face Interpolation Table
MAX_FIT_TERMS = 10_000
#: ImageTextures of a substitute model sent over the network
MAX_SCENE_IMAGES = 16
#: pixels per side of a texture image
MAX_IMAGE_SIDE = 8192
#: pixels of any one image in an FDP that arrives over the network (checked from the
#: image's header before a pixel is decoded: a 1.8 KB PNG can declare 8192x8192, 200 MB
#: decoded); ``serve --max-image-pixels`` and ``Receiver(max_image_pixels=)`` change it
MAX_WIRE_IMAGE_PIXELS = 2048 * 2048
#: the side of the texture a receiver keeps for drawing (larger atlases are reduced:
#: a call tile is at most a few hundred pixels high)
MAX_RECEIVER_TEXTURE_SIDE = 1024

# ----------------------------------------------------------------- streams
#: frames skipped between two FBA planes.  With it the syntax bounds a plane (at most 75
#: arithmetic-coded symbols, and a skip of this many frames takes 35 kB), so a live
#: decoder never buffers more than that beyond what it has been fed
MAX_PLANE_FRAMES_SKIP = 1 << 20
#: the largest frame number of a ``.fap`` stream (a year at 1000 fps is 3.2e10)
MAX_FRAME_NUMBER = 1 << 40
#: frames of a stream read from a file (a ``.fap`` or ``.fba``), frames one call of the
#: live decoder returns, and frames of a video (11 hours at 25 fps)
MAX_STREAM_FRAMES = 1_000_000
#: damage messages kept per stream (all are counted)
MAX_DAMAGE_REPORTS = 100

# ----------------------------------------------------------------- the network (docs/protocol.md)
#: one WebSocket message (a session header with its FDP is the largest; websockets
#: refuses a frame that declares more before reading it).  The server keeps one copy of
#: each sender's header: this bounds its memory per participant (MAX_SERVER_PARTICIPANT_BYTES)
MAX_MESSAGE_BYTES = 12 * MiB
#: an FDP from the network once inflated (its parts then meet the file limits above)
MAX_FDP_WIRE_BYTES = 48 * MiB
#: one access unit (one FBA plane): a legal plane is at most a few hundred bytes
MAX_AU_BYTES = 4 * KiB
#: a control message's JSON (hello, welcome, the session header's fields, events)
MAX_CONTROL_BYTES = 16 * KiB
#: characters of a room or participant name (letters, digits, "_" and "-")
MAX_NAME_CHARS = 32
#: participants sending in one room, and connections in one room
MAX_ROOM_SENDERS = 32
MAX_ROOM_CONNECTIONS = 256
#: messages a connection may send per second, sustained (a burst of twice that is let
#: through); 100 fps of planes plus keep-alives fit
MAX_MESSAGES_PER_SECOND = 200
#: bytes a connection may send per second, sustained; one session header may come as a
#: burst on top (up to MAX_MESSAGE_BYTES)
MAX_BYTES_PER_SECOND = 64 * KiB
#: session headers a connection may send per minute (each one re-personalises the face)
MAX_HEADERS_PER_MINUTE = 6
#: seconds an FDP check (the server) or a personalisation (a receiver) may take in its
#: worker process before the worker is killed and the FDP refused
MAX_FDP_CHECK_SECONDS = 10.0
MAX_PERSONALISE_SECONDS = 30.0
#: worker processes for FDP checks and personalisation (per serve or receiving process)
FDP_WORKERS = 2
#: address space of one such worker process (a hostile FDP fails there, not here)
MAX_WORKER_BYTES = 3 * 1024 * MiB
#: memory growth per participant, measured (``bench --only-call``, tests/test_hostile_peers.py)
#: with the worst FDP the limits allow: at a receiver, and at the server
MAX_RECEIVER_PARTICIPANT_BYTES = 64 * MiB
MAX_SERVER_PARTICIPANT_BYTES = 16 * MiB
#: messages and bytes waiting for one receiver; beyond, its queue is cut back to what it
#: needs to catch up (a slow receiver never stalls the room)
MAX_QUEUED_MESSAGES = 1024
MAX_QUEUED_BYTES = 64 * MiB
