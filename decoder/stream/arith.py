"""The adaptive arithmetic coder of the FBA bitstream: the 16-bit integer engine of H.263
Annex E ("syntax-based arithmetic coding"), which the MPEG-4 reference FAP codec uses,
with adaptive frequency models.

* Interval ``[low, high]`` on 16 bits (``TOP = 65535``), renormalised with the quarter
  points ``Q1 = 16384``, ``Q2 = 32768``, ``Q3 = 49152`` (pending "opposite" bits for the
  middle half).
* Models hold cumulative counts in *decreasing* order: ``cumul[0]`` is the total,
  ``cumul[n] = 0``, symbol ``k`` owns ``[cumul[k+1], cumul[k])``.  A new model is uniform
  (``cumul[j] = n - j``).  :meth:`AdaptiveModel.update` adds one to the symbol's count;
  when the total reaches ``MAX_FREQUENCY`` (16383) every count is halved, rounding up.
* A block starts with :meth:`ArithmeticDecoder.start` (16 bits into ``code_value``) and
  ends with :meth:`ArithmeticEncoder.flush` (one more pending bit, then a 0 or a 1 after
  ``low < Q1``).  The encoder has then written two bits more than the renormalisation
  shifts, the decoder has read sixteen more, so :meth:`ArithmeticDecoder.finish` gives
  back fourteen bits and the next field is read where the encoder wrote it.
* Emulation prevention (:mod:`.bits`) applies to the coded bits only, its zero count
  starting again at every block's start and flush.
"""
from __future__ import annotations

import numpy as np

from .bits import BitReader, BitWriter

__all__ = ["AdaptiveModel", "ArithmeticEncoder", "ArithmeticDecoder", "MAX_FREQUENCY"]

Q1, Q2, Q3, TOP = 16384, 32768, 49152, 65535
MAX_FREQUENCY = 16383
LOOKAHEAD_GIVEN_BACK = 14


class AdaptiveModel:
    """Counts for symbols ``0 .. n-1`` (cumulative, decreasing; see the module docstring)."""

    __slots__ = ("n", "neg", "total")

    def __init__(self, n: int):
        if not 1 <= n < MAX_FREQUENCY:
            raise ValueError(f"model of {n} symbols: 1 .. {MAX_FREQUENCY - 1} are possible")
        self.n = n
        # the cumulative counts, negated so that they increase (what searchsorted needs);
        # one array, one slice update per symbol
        self.neg = np.arange(-n, 1, dtype=np.int64)
        self.total = n                         # cumul[0], as a Python int

    @property
    def cumul(self) -> np.ndarray:
        return -self.neg

    @property
    def freq(self) -> np.ndarray:
        return self.neg[1:] - self.neg[:-1]

    def update(self, s: int) -> None:
        self.neg[: s + 1] -= 1
        self.total += 1
        if self.total >= MAX_FREQUENCY:
            f = (self.freq + 1) // 2
            c = np.zeros(self.n + 1, np.int64)
            c[:-1] = np.cumsum(f[::-1])[::-1]
            self.neg = -c
            self.total = int(c[0])


class ArithmeticEncoder:
    def __init__(self, out: BitWriter):
        self.out = out
        self.low, self.high, self.pending = 0, TOP, 0

    def _emit(self, b: int) -> None:
        self.out.coded_extend((b,) + (1 - b,) * self.pending)
        self.pending = 0

    def encode(self, s: int, model: AdaptiveModel) -> None:
        if not 0 <= s < model.n:
            raise ValueError(f"symbol {s} outside the model's 0..{model.n - 1}")
        total = model.total
        c0, c1 = model.neg[s:s + 2].tolist()
        length = self.high - self.low + 1
        self.high = self.low - 1 + (length * -c0) // total
        self.low = self.low + (length * -c1) // total
        low, high, pending = self.low, self.high, self.pending
        run: list[int] = []                     # the bits this symbol emits, written at once
        while True:
            if high < Q2:
                run.append(0)
                if pending:
                    run.extend((1,) * pending)
                    pending = 0
            elif low >= Q2:
                run.append(1)
                if pending:
                    run.extend((0,) * pending)
                    pending = 0
                low -= Q2
                high -= Q2
            elif low >= Q1 and high < Q3:
                pending += 1
                low -= Q1
                high -= Q1
            else:
                break
            low = 2 * low
            high = 2 * high + 1
        if run:
            self.out.coded_extend(run)
        self.low, self.high, self.pending = low, high, pending

    def flush(self) -> None:
        self.pending += 1
        self._emit(0 if self.low < Q1 else 1)
        self.low, self.high, self.pending = 0, TOP, 0
        self.out.end_block()


class ArithmeticDecoder:
    def __init__(self, src: BitReader):
        self.src = src
        self.low, self.high, self.code = 0, TOP, 0

    def start(self) -> None:
        self.src.begin_block()
        self.low, self.high = 0, TOP
        self.code = self.src.coded_bits(16)

    def decode(self, model: AdaptiveModel) -> int:
        neg = model.neg
        total = model.total
        low, high, code = self.low, self.high, self.code
        length = high - low + 1
        cum = ((code - low + 1) * total - 1) // length
        # first k >= 1 with cumul[k] <= cum (cumul decreases): the symbol is k - 1
        k = int(neg.searchsorted(-cum))
        n = model.n
        k = 1 if k < 1 else (n if k > n else k)
        c0, c1 = neg[k - 1:k + 1].tolist()
        high = low - 1 + (length * -c0) // total
        low = low + (length * -c1) // total
        # renormalise: the shifts depend on low and high alone, and code - low only
        # doubles and takes in a bit at each, so the bits are read at once afterwards
        diff = code - low
        shifts = 0
        while True:
            if high < Q2:
                pass
            elif low >= Q2:
                low -= Q2
                high -= Q2
            elif low >= Q1 and high < Q3:
                low -= Q1
                high -= Q1
            else:
                break
            low = 2 * low
            high = 2 * high + 1
            shifts += 1
        if shifts:
            code = low + (diff << shifts) + self.src.coded_bits(shifts)
        else:
            code = low + diff
        self.low, self.high, self.code = low, high, code
        return k - 1

    def finish(self) -> None:
        self.src.rewind(LOOKAHEAD_GIVEN_BACK)
