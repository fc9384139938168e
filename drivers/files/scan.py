"""Turn the numeric body of a text recording into float64s in one compiled pass, keeping per line how many
numbers it held, so that readers check a file's structure on whole arrays and report a bad line exactly.

numpy's own text parsers (loadtxt, fromstring) manage about 0.4 M lines of 12 numbers a second here
(NTU at ~15,000 frames/s), too slow for hour-long recordings; this scanner reads ~350 MB/s. Numbers are
decimal with optional sign, fraction and exponent; the value is the correctly rounded one whenever the
digits make an integer below 2**53 and the decimal exponent is within +-22 (every file seen so far),
otherwise within about an ulp. Anything else on a line (a word, "nan", "1.2.3", an overflow to infinity)
stops the scan there: that line is the file's first bad one.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from numba import njit

from physkel.dynamics.numba_cache import configure

configure()

_POW10 = np.array([10.0 ** k for k in range(23)])


class RecordingError(ValueError):
    """A file that does not hold what its format promises; the one-line message names the file, where in it
    (line, frame, body, joint) and what was expected versus found."""


@njit(cache=True, nogil=True)
def _scan(buf, sep, values, counts, starts):
    """Numbers of `buf` (uint8) split on blanks and on byte `sep` (-1 for none) into `values` (room for
    len(buf) // 2 + 1), numbers per line into `counts` and each line's first byte into `starts` (zeros, one
    per line); returns how many values, and the line and byte of the first token that is not a number
    (-1). The caller allocates: allocating here, and returning the arrays, was a third of its compile,
    which a daemon replaying a file does before its first frame."""
    n = buf.size
    line, nv, i = 0, 0, 0
    while i < n:
        c = buf[i]
        if c == 10:
            line += 1
            starts[line] = i + 1
            i += 1
            continue
        if c == 32 or c == 9 or c == 13 or c == sep:
            i += 1
            continue
        j = i
        negative = c == 45
        if c == 45 or c == 43:
            j += 1
        mantissa, kept, digits, exponent = 0, 0, 0, 0
        while j < n and 48 <= buf[j] <= 57:
            if kept < 18:
                mantissa = mantissa * 10 + (buf[j] - 48)
                kept += mantissa > 0
            else:
                exponent += 1
            digits += 1
            j += 1
        if j < n and buf[j] == 46:
            j += 1
            while j < n and 48 <= buf[j] <= 57:
                if kept < 18:
                    mantissa = mantissa * 10 + (buf[j] - 48)
                    kept += mantissa > 0
                    exponent -= 1
                digits += 1
                j += 1
        if digits > 0 and j < n and (buf[j] == 101 or buf[j] == 69):
            j += 1
            sign = 1
            if j < n and (buf[j] == 45 or buf[j] == 43):
                sign = -1 if buf[j] == 45 else 1
                j += 1
            e, edigits = 0, 0
            while j < n and 48 <= buf[j] <= 57:
                e = min(e * 10 + (buf[j] - 48), 100000)
                edigits += 1
                j += 1
            digits *= edigits > 0
            exponent += sign * e
        end = j >= n or buf[j] == 32 or buf[j] == 9 or buf[j] == 13 or buf[j] == 10 or buf[j] == sep
        if digits == 0 or not end:
            return nv, line, i
        v = float(mantissa)
        if mantissa == 0:
            v = 0.0                               # 0e99999: zero, not 0 * inf
        elif exponent >= 0:
            v = v * _POW10[exponent] if exponent <= 22 else v * 1e22 * 10.0 ** (exponent - 22)
        elif exponent >= -22:
            v = v / _POW10[-exponent]
        else:
            v = v / 1e22 / 10.0 ** (-exponent - 22)
        if v == np.inf:
            return nv, line, i
        values[nv] = -v if negative else v
        nv += 1
        counts[line] += 1
        i = j
    return nv, -1, -1


class Text:
    """A scanned text: `values` (all numbers in order), `counts[i]` numbers on line i, `offsets[i]` index in
    `values` of line i's first number, `starts[i]` its first byte; trailing blank lines dropped.
    `locate(i)` words where line i is (default "line N", N counted in the whole file from `first_line`);
    `fail` raises the one-line error and keeps the line in `failed_at`."""

    def __init__(self, source: str, data: bytes, *, sep: bytes = b"", first_line: int = 1,
                 locate: Callable[[int], str] | None = None):
        self.source, self.data, self._sep, self.failed_at = source, data, sep, -1
        self.locate = locate or (lambda i: f"line {first_line + i}")
        lines = data.count(b"\n") + 1
        values, counts, self.starts = np.empty(len(data) // 2 + 1), np.zeros(lines, np.int64), np.zeros(lines, np.int64)
        nv, self.bad, self._bad_at = _scan(np.frombuffer(data, np.uint8), sep[0] if sep else -1, values, counts,
                                           self.starts)
        self.values = values[:nv]
        n = len(counts) if self.bad < 0 else self.bad + 1
        while n and self.bad != n - 1 and counts[n - 1] == 0:
            n -= 1
        self.counts = counts[:n]
        if self.bad >= 0:
            self.counts[self.bad] = -1
        self.offsets = np.concatenate(([0], np.cumsum(np.maximum(self.counts, 0))))

    @property
    def n_lines(self) -> int:
        return len(self.counts)

    def line(self, i: int) -> str:
        end = self.data.find(b"\n", self.starts[i])
        return self.data[self.starts[i]:None if end < 0 else end].decode("utf-8", "replace").strip()

    def found(self, i: int) -> str:
        if i >= self.n_lines:
            return "end of file"
        if i == self.bad:
            near = self.data[self._bad_at:self._bad_at + 40]
            stops = b" \t\r\n" + self._sep       # the scanner's separators (not all of bytes.split's)
            end = next((k for k, c in enumerate(near) if c in stops), len(near))
            return repr(near[:end].decode("utf-8", "replace"))
        return f"{self.counts[i]} number" + ("" if self.counts[i] == 1 else "s")

    def fail(self, i: int, expected: str, found: str | None = None):
        self.failed_at = i
        raise RecordingError(f"{self.source}: {self.locate(i)}: expected {expected}, "
                             f"found {self.found(i) if found is None else found}")

    def rows(self, first: int, n: int, width: int) -> np.ndarray:
        """Lines first..first+n-1 as an (n, width) view; each must hold exactly `width` numbers."""
        counts = self.counts[first:first + n]
        if len(counts) < n or (counts != width).any():
            wrong = np.flatnonzero(counts != width)
            self.fail(first + (wrong[0] if len(wrong) else len(counts)), f"{width} numbers")
        start = self.offsets[first]
        return self.values[start:start + n * width].reshape(n, width)

    def integer(self, i: int, what: str) -> int:
        """Line i as one non-negative integer (a count)."""
        if i >= self.n_lines or self.counts[i] != 1:
            self.fail(i, what)
        v = self.values[self.offsets[i]]
        if v != int(v) or v < 0:
            self.fail(i, what, repr(self.line(i)))
        return int(v)

    def end(self, i: int) -> None:
        """The format's content stopped at line i: anything after it is an error."""
        if i < self.n_lines:
            self.fail(i, "end of file", f"more data ({self.line(i)[:30]!r})")
