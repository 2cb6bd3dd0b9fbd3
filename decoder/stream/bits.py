"""Bit-level reading and writing for the FBA bitstream, with MPEG start codes and the
start-code emulation prevention of the arithmetic-coded data.

Emulation prevention follows the reference FAP codec's lineage (Visage SDK's
``bit_in_psc_layer`` / ``bit_out_psc_layer``): only the bits of an arithmetic-coded
block count.  The count of consecutive zeros starts at 0 at every block's start (the
decoder's reset) and after every block's flush (the encoder's); when 22 zeros have gone
by, the *next* coded bit is preceded by a stuffed ``1``, which the reader checks and
drops.  Raw fields (headers, masks, ``viseme_def``) are written as they are and never
counted.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ["MAX_ZEROS", "START_CODE_PREFIX", "BitReader", "BitWriter", "BitstreamError", "NeedMoreData"]

START_CODE_PREFIX = b"\x00\x00\x01"
MAX_ZEROS = 22
LOOKAHEAD_PAD = 16          # bits of zeros an arithmetic decoder may read past the end
#: each byte value as 8 bytes of 0/1, most significant bit first
_BYTE_BITS = tuple(bytes((v >> k) & 1 for k in range(7, -1, -1)) for v in range(256))


class BitstreamError(InputError):
    """A damaged or unsupported bitstream: the message names the bit position."""

    def __init__(self, message: str, source: str | None = None, bit: int | None = None):
        self.bit = bit
        super().__init__(message, source, offset=None if bit is None else f"bit {bit}, byte {bit // 8}")


class NeedMoreData(BitstreamError):
    """A streaming reader reached the end of the bytes received so far."""


class BitWriter:
    def __init__(self):
        self._bits: list[int] = []
        self._zeros = 0

    def __len__(self) -> int:
        return len(self._bits)

    def bit(self, b: int) -> None:
        """One raw payload bit (a header or mask field: not counted for emulation
        prevention)."""
        self._bits.append(1 if b else 0)

    def coded_bit(self, b: int) -> None:
        """One bit of an arithmetic-coded block: a ``1`` is stuffed first when the 22
        coded bits before it were zeros."""
        self.coded_extend((1 if b else 0,))

    def extend(self, other: BitWriter, start: int = 0) -> None:
        """Append ``other``'s bits from bit ``start`` (a stretch coded apart, which
        begins after a start code or a flush, so its stuffing is its own)."""
        self._bits.extend(other._bits[start:])
        self._zeros = other._zeros

    def coded_extend(self, run) -> None:
        """:meth:`coded_bit` of every bit of ``run`` (0s and 1s), in one call."""
        bits, zeros = self._bits, self._zeros
        for v in run:
            if zeros == MAX_ZEROS:
                bits.append(1)
                zeros = 0
            bits.append(v)
            zeros = 0 if v else zeros + 1
        self._zeros = zeros

    def end_block(self) -> None:
        """An arithmetic-coded block was flushed: the zero count starts again."""
        self._zeros = 0

    def bits(self, value: int, n: int) -> None:
        """``value`` as ``n`` bits, most significant first."""
        if n and not 0 <= value < (1 << n):
            raise ValueError(f"{value} does not fit in {n} bits")
        for k in range(n - 1, -1, -1):
            self.bit((value >> k) & 1)

    def bits_at(self, at: int, n: int) -> list[int]:
        """The ``n`` bits written from bit ``at``."""
        return list(self._bits[at:at + n])

    def insert_raw(self, at: int, bits) -> None:
        """Put raw ``bits`` (header fields: not counted for emulation prevention) in
        place of the one bit at ``at``, in a stretch already written (arithmetic
        blocks count their zeros from their own start, so what follows is unchanged)."""
        self._bits[at:at + 1] = [1 if b else 0 for b in bits]

    def start_code(self, code: int) -> None:
        """Byte-align (a 0 then 1s; nothing at the very start) and write ``0x000001`` +
        ``code``; resets the zero count."""
        if self._bits:
            self._bits.append(0)
            while len(self._bits) % 8:
                self._bits.append(1)
        for byte in START_CODE_PREFIX + bytes([code]):
            self._bits.extend((byte >> k) & 1 for k in range(7, -1, -1))
        self._zeros = 0

    def stuffed_bytes(self) -> bytes:
        """The bits so far with the alignment stuffing that precedes a start code (a 0,
        then 1s to the byte boundary), but no code: a plane standing alone."""
        self._bits.append(0)
        while len(self._bits) % 8:
            self._bits.append(1)
        self._zeros = 0
        return self.to_bytes()

    def to_bytes(self) -> bytes:
        bits = np.array(self._bits, np.uint8)
        pad = (-len(bits)) % 8
        if pad:
            bits = np.r_[bits, np.ones(pad, np.uint8)]
        return np.packbits(bits).tobytes()


class BitReader:
    """Reads payload bits (dropping emulation-prevention bits) and finds start codes.

    ``record()``/``rewind(k)`` let the arithmetic decoder give back the bits it read ahead."""

    def __init__(self, data: bytes = b"", source: str | None = None, complete: bool = True):
        """``complete=False``: more bytes may follow (a live stream); reading past the
        end raises :class:`NeedMoreData` instead of padding or reporting truncation.
        :meth:`extend` adds bytes, :meth:`discard` forgets decoded ones."""
        self.data = bytearray(data)
        self.source = source
        self.complete = complete
        # one byte per bit: indexing a bytes-like object is much faster than a numpy array
        self._bits = bytearray(np.unpackbits(np.frombuffer(self.data, np.uint8)).tobytes()) if self.data \
            else bytearray()
        self.n = len(self._bits)
        self.pos = 0
        self._zeros = 0
        self._history: list[int] = []     # pos * 32 + zeros before each bit, while recording
        self._recording = False
        self._padded = 0
        self._start_code_at: int | None = None   # where a read-ahead met 23 zeros (a start code)
        self.origin = 0                   # bits before data[0] in the whole stream (for messages)

    def extend(self, data: bytes) -> None:
        """More bytes of the stream (unpacked once: the cost is linear in the bytes)."""
        if data:
            self.data += data
            if len(data) < 64:          # a few bytes of a live stream: a table beats numpy's overhead
                self._bits += b"".join(map(_BYTE_BITS.__getitem__, data))
            else:
                self._bits += np.unpackbits(np.frombuffer(bytes(data), np.uint8)).tobytes()
            self.n = len(self._bits)

    def discard(self, n_bytes: int) -> None:
        """Forget the first ``n_bytes`` (decoded already); positions stay the same in
        messages (:attr:`origin` grows)."""
        if n_bytes <= 0:
            return
        del self.data[:n_bytes]
        del self._bits[:8 * n_bytes]
        self.n = len(self._bits)
        self.pos -= 8 * n_bytes
        self.origin += 8 * n_bytes

    def state(self) -> tuple[int, int]:
        """Where the reader is (to go back to after an incomplete plane)."""
        return self.pos, self._zeros

    def restore(self, state: tuple[int, int]) -> None:
        self.pos, self._zeros = state
        self._recording = False
        self._history = []
        self._padded = 0
        self._start_code_at = None

    def only_padding_left(self) -> bool:
        """Less than a byte is left and it is all ones (the stuffing of a last byte)."""
        return self.n - self.pos < 8 and all(self._bits[self.pos:])

    # ---------------------------------------------------------------- payload bits
    def bit(self) -> int:
        """One raw payload bit."""
        if self.pos >= self.n:
            if not self.complete:
                raise NeedMoreData("more data needed", self.source, self.pos)
            raise self.error("the stream ends in the middle of a plane (truncated)")
        b = self._bits[self.pos]
        self.pos += 1
        return b

    def begin_block(self) -> None:
        """An arithmetic-coded block starts here (the decoder's reset): the zero count
        starts again, and the bits read from here on are recorded (see :meth:`rewind`)."""
        self._zeros = 0
        self.record()

    def coded_bit(self) -> int:
        """One bit of an arithmetic-coded block, the stuffed ``1`` after 22 coded zeros
        checked and dropped.  The arithmetic decoder reads ahead of its block's end (and
        gives those bits back), so past the end of the data it reads zeros, and a
        missing stuffed bit there (the zeros of a start code) is noted, not an error:
        :meth:`rewind` decides whether the block really ran into it."""
        if self._recording:
            self._history.append(self.pos * 32 + self._zeros)
        if self._zeros == MAX_ZEROS:
            if self.pos >= self.n:
                if not self.complete:
                    raise NeedMoreData("more data needed", self.source, self.pos)
                self._zeros = 0
                return self._pad()
            if self._bits[self.pos] != 1:
                if self._start_code_at is None:
                    self._start_code_at = self.pos
                self._zeros = 0
            else:
                self.pos += 1                      # the stuffed 1
                self._zeros = 0
        if self.pos >= self.n:
            if not self.complete:
                raise NeedMoreData("more data needed", self.source, self.pos)
            return self._pad()
        b = self._bits[self.pos]
        self.pos += 1
        if b:
            self._zeros = 0
            return 1
        self._zeros += 1
        return 0

    def coded_bits(self, n: int) -> int:
        """``n`` bits of an arithmetic-coded block as an integer, most significant first
        (:meth:`coded_bit` ``n`` times; the common case -- no stuffing due, data at
        hand -- without a call per bit)."""
        bits, hist, rec, end = self._bits, self._history, self._recording, self.n
        pos, zeros = self.pos, self._zeros
        v = 0
        for _ in range(n):
            if zeros == MAX_ZEROS or pos >= end:
                self.pos, self._zeros = pos, zeros
                b = self.coded_bit()
                pos, zeros = self.pos, self._zeros
            else:
                if rec:
                    hist.append(pos * 32 + zeros)
                b = bits[pos]
                pos += 1
                zeros = 0 if b else zeros + 1
            v = 2 * v + b
        self.pos, self._zeros = pos, zeros
        return v

    def _pad(self) -> int:
        """A zero past the end of complete data, for an arithmetic decoder's read-ahead
        (at most LOOKAHEAD_PAD of them)."""
        if self._padded >= LOOKAHEAD_PAD:
            raise self.error("the stream ends in the middle of a plane (truncated)")
        self._padded += 1
        self.pos += 1
        return 0

    def bits(self, n: int) -> int:
        v = 0
        for _ in range(n):
            v = (v << 1) | self.bit()
        return v

    def record(self) -> None:
        self._history = []
        self._recording = True
        self._padded = 0
        self._start_code_at = None

    def rewind(self, k: int) -> None:
        """Give back the last ``k`` bits read since :meth:`record`; stop recording."""
        if k:
            self.pos, self._zeros = divmod(self._history[-k], 32)
        self._recording = False
        self._history = []
        if self.pos > self.n:
            raise self.error("the stream ends in the middle of a plane (truncated)")
        if self._start_code_at is not None and self.pos >= self._start_code_at:
            # a real block ends before the stuffing and the start code's zeros, so its
            # read-ahead is given back in front of them: this block read into the code
            at, self._start_code_at = self._start_code_at, None
            raise BitstreamError("a plane runs into a start code (damage)", self.source, self.origin + at)
        self._start_code_at = None

    # ---------------------------------------------------------------- start codes
    def _aligned_after_stuffing(self) -> int | None:
        """If the bits from here are ``0 1...1`` up to a byte boundary, that boundary."""
        p = self.pos
        if p >= self.n or self._bits[p] != 0:
            return None
        p += 1
        while p % 8:
            if p >= self.n or self._bits[p] != 1:
                return None
            p += 1
        return p

    def at_stuffed_end(self) -> bool:
        """The rest of the data is exactly the alignment stuffing (a plane standing alone
        ends so)."""
        return self._aligned_after_stuffing() == self.n

    def at_start_code(self) -> int | None:
        """The start code value that follows the alignment stuffing here, or None."""
        p = self._aligned_after_stuffing()
        if p is None:
            return None
        b = p // 8
        if self.data[b:b + 3] == START_CODE_PREFIX and b + 3 < len(self.data):
            return self.data[b + 3]
        return None

    def take_start_code(self) -> int:
        p = self._aligned_after_stuffing()
        code = self.at_start_code()
        if code is None:
            raise self.error("expected a start code")
        self.pos = p + 32
        self._zeros = 0
        return code

    def seek_start_code(self, codes: tuple[int, ...], start_bit: int | None = None,
                        end_after: int | None = None) -> int | None:
        """Move to the next byte-aligned ``0x000001XX`` with ``XX`` in ``codes`` at or
        after ``start_bit``, and, with ``end_after``, ending after that bit (a start
        code that damaged data ran into still counts, one already taken does not);
        returns the code (positioned just after it) or None."""
        b = ((self.pos if start_bit is None else start_bit) + 7) // 8
        while True:
            k = self.data.find(START_CODE_PREFIX, b)
            if k < 0 or k + 3 >= len(self.data):
                self.pos = self.n
                return None
            if self.data[k + 3] in codes and (end_after is None or (k + 4) * 8 > end_after):
                self.pos = (k + 4) * 8
                self._zeros = 0
                return self.data[k + 3]
            b = k + 1

    def start_code_may_follow(self) -> bool:
        """True if the bits from here to the end of the data so far are the beginning of
        alignment stuffing and a start code (a live stream must wait for the rest)."""
        p = self.pos
        if p >= self.n:
            return True
        if self._bits[p] != 0:
            return False
        p += 1
        while p % 8:
            if p >= self.n:
                return True
            if self._bits[p] != 1:
                return False
            p += 1
        tail = self.data[p // 8:]
        return len(tail) < 4 and START_CODE_PREFIX.startswith(tail[:3])

    @property
    def exhausted(self) -> bool:
        return self.pos >= self.n

    def error(self, message: str) -> BitstreamError:
        return BitstreamError(message, self.source, self.origin + min(self.pos, self.n))
