"""Coded text: a systematic block code over the codebook's classes, decoded soft (``docs/messages.md``).

A symbol flown once on a look-alike codebook is often erased: its class probabilities at its end
stay below the threshold although they lean, mostly the right way. Repeating every symbol ``R``
times (``executions_per_symbol``) buys certainty symbol by symbol; a code spends the same airtime
on parity symbols and lets the *message* be decided from every symbol's probabilities at once.

**Blocks.** The text's UTF-8 bytes are cut into blocks of :data:`BLOCK_BYTES` bytes (the last may
be shorter). A block of ``b`` bytes has the value ``v = sum_j byte_j 256^(b-1-j)`` and is sent as

* ``k`` data digits: ``v`` in base ``C`` (``C`` = classes), most significant first, ``k`` the
  smallest with ``C^k >= 256^b`` (:func:`data_digits`; 3 classes: 11 for two bytes);
* ``n - k`` parity digits ``p_j = sum_i d_i G[i, j]`` with ``n = ceil(k / rate)``
  (:func:`block_length`), ``G`` the code's fixed ``k x (n - k)`` matrix (:func:`parity_matrix`,
  from a documented integer generator, so that any implementation builds the same code) and the
  arithmetic that of the field GF(C) when ``C`` is a prime power (:func:`field_tables`; 3 classes:
  mod 3), else mod ``C``.

Digit ``d`` is the codebook's ``d``-th class, as for uncoded text. The blocks are interleaved
symbol by symbol (:func:`symbol_positions`); the receiver is told the number of bytes (or of
symbols, which fixes it, :func:`bytes_for_symbols`).

**Soft decoding** (:func:`decode_block`). Every symbol's class prior is uniform (the message
receiver re-expands each symbol over all classes with equal weights), so the class probabilities
``P_i`` at a symbol's end are its likelihoods up to a constant; treating the symbols' views as
independent given the classes, the posterior over a block's ``256^b`` values is

    P(v | views) ∝ prod_i P_i(c_i(v))        (uniform prior over v),

evaluated for every value (65536 for two bytes), in log space. The block is *decided* when its
most probable value's probability is above the threshold, otherwise *erased* (all its bytes
unknown). The product ignores the dependence that the shared receiver pose puts between the
symbols; the measured calibration is in ``docs/messages.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.jsonio import short_repr
from fg_motioncomm.geometry import Array
from fg_motioncomm.metrics import DECISION_THRESHOLD, above_threshold

#: Bytes per code block: 2 (65536 values, each scored in a soft decoding).
BLOCK_BYTES = 2
#: Default code rate of ``fgmc send`` (data digits / symbols sent): about three symbols per data digit.
DEFAULT_CODE_RATE = 1.0 / 3.0
#: Lowest code rate: 8 symbols per data digit (below it the tables grow past 100 MB for 2 classes
#: while a text is better sent twice).
MIN_CODE_RATE = 1.0 / 8.0
#: Seed of the parity matrix's integer generator (:func:`parity_matrix`).
CODE_SEED = 20261220
#: Floor on a class probability in the soft decoding (a symbol's probability of exactly 0 for the
#: class sent would veto the true value; ``log(1e-6)`` = -13.8 nats caps one symbol's say).
PROBABILITY_FLOOR = 1e-6


def check_code_rate(rate: float) -> float:
    """``rate`` if ``MIN_CODE_RATE <= rate <= 1``, else ``InputError`` (``code_rate: ...``).

    Parameters
    ----------
    rate : float
        Data digits per symbol sent.
    """
    try:
        r = float(rate)
    except (TypeError, ValueError):
        r = math.nan
    if not math.isfinite(r) or not MIN_CODE_RATE <= r <= 1.0:
        raise InputError(f"code_rate: expected a number in [1/{round(1 / MIN_CODE_RATE)}, 1], got {short_repr(rate)}")
    return r


def data_digits(n_bytes: int, n_classes: int) -> int:
    """Base-``C`` digits of a block of ``n_bytes`` bytes: the smallest ``k`` with ``C^k >= 256^n_bytes``."""
    C = int(n_classes)
    if C < 2:
        raise InputError(f"classes: a message needs at least 2 classes, got {C}")
    k, top = 1, 256 ** int(n_bytes)
    while C**k < top:
        k += 1
    return k


def block_length(n_bytes: int, n_classes: int, rate: float) -> int:
    """Symbols ``n = ceil(k / rate)`` of a block of ``n_bytes`` bytes (``k`` data digits).

    ``k / rate`` within 1e-9 of its own size above an integer counts as that integer, so that a
    rate written as a decimal fraction (1/7 = 0.142857...) gives the block length of the fraction.
    """
    k = data_digits(n_bytes, n_classes)
    x = k / check_code_rate(rate)
    return max(k, math.ceil(x - 1e-9 * x))


def block_sizes(n_bytes: int) -> list[int]:
    """Bytes per block of a text of ``n_bytes`` bytes: :data:`BLOCK_BYTES` each, the last the rest."""
    full, rest = divmod(int(n_bytes), BLOCK_BYTES)
    return [BLOCK_BYTES] * full + ([rest] if rest else [])


def coded_length(n_bytes: int, n_classes: int, rate: float) -> int:
    """Symbols of a coded text of ``n_bytes`` bytes."""
    return sum(block_length(b, n_classes, rate) for b in block_sizes(n_bytes))


def bytes_for_symbols(n_symbols: int, n_classes: int, rate: float) -> int:
    """The number of bytes whose coded text is ``n_symbols`` symbols long, else ``InputError``."""
    if int(n_symbols) < 1:
        raise InputError(f"symbols: a coded text has at least one symbol, got {n_symbols}")
    n_full = block_length(BLOCK_BYTES, n_classes, rate)
    full, rest = divmod(int(n_symbols), n_full)
    for b in range(BLOCK_BYTES):  # the last block's bytes (0: none)
        if rest == (block_length(b, n_classes, rate) if b else 0):
            return full * BLOCK_BYTES + b
    raise InputError(
        f"symbols: {n_symbols} symbols are no coded text of {n_classes} classes at rate {rate:.3g} "
        f"(blocks of {n_full} symbols per {BLOCK_BYTES} bytes)"
    )


def _read_only(a: Array) -> Array:
    """``a`` made read-only (a cached table that callers share)."""
    a.setflags(write=False)
    return a


def _prime_power(q: int) -> tuple[int, int] | None:
    """``(p, m)`` with ``q = p^m``, ``p`` prime, or ``None``."""
    for p in range(2, q + 1):
        if q % p == 0:
            m, r = 0, q
            while r % p == 0:
                r, m = r // p, m + 1
            return (p, m) if r == 1 else None
    return None


def _poly_mod(a: list[int], f: list[int], p: int) -> list[int]:
    """``a mod f`` over GF(p) (coefficients lowest degree first, ``f`` monic)."""
    a = list(a)
    while len(a) >= len(f):
        c = a[-1]
        if c:
            shift = len(a) - len(f)
            for i, y in enumerate(f):
                a[shift + i] = (a[shift + i] - c * y) % p
        a.pop()
    return a


@lru_cache(maxsize=16)
def field_tables(q: int) -> tuple[Array, Array]:
    """Addition and multiplication tables of the symbols' arithmetic, each shape (q, q), int64.

    ``q = p^m`` a prime power: the field GF(q), element ``x`` the polynomial whose coefficients are
    ``x``'s base-``p`` digits (lowest first), modulo the first monic irreducible polynomial of
    degree ``m`` in the order of those digits; ``q`` prime: arithmetic mod ``q``. Any other ``q``:
    the integers mod ``q`` (not a field: the code's distance is lower).
    """
    pm = _prime_power(q)
    a = np.arange(q)
    if pm is None or pm[1] == 1:
        return _read_only((a[:, None] + a) % q), _read_only((a[:, None] * a) % q)
    p, m = pm

    def digits(x: int) -> list[int]:
        return [(x // p**i) % p for i in range(m)]

    def number(d: list[int]) -> int:
        return sum(int(c) * p**i for i, c in enumerate(d))

    def irreducible(f: list[int]) -> bool:
        for deg in range(1, m // 2 + 1):
            for g in range(p**deg):
                if not any(_poly_mod(f, [(g // p**i) % p for i in range(deg)] + [1], p)):
                    return False
        return True

    f = next(digits(c) + [1] for c in range(p**m) if irreducible(digits(c) + [1]))
    add = np.array([[number([(x + y) % p for x, y in zip(digits(u), digits(v), strict=True)]) for v in a] for u in a])
    mul = np.empty((q, q), dtype=np.int64)
    for u in a:
        for v in a:
            prod = [0] * (2 * m - 1)
            for i, x in enumerate(digits(u)):
                for j, y in enumerate(digits(v)):
                    prod[i + j] = (prod[i + j] + x * y) % p
            mul[u, v] = number((_poly_mod(prod, f, p) + [0] * m)[:m])
    return _read_only(add.astype(np.int64)), _read_only(mul)


def _parity(d: Array, G: Array, q: int) -> Array:
    """Parity digits ``sum_i d_i G[i, :]`` in the symbols' arithmetic; ``d`` shape (N, k) -> (N, n - k)."""
    pm = _prime_power(q)
    if pm is None or pm[1] == 1:  # arithmetic mod q
        return d @ G % q
    add, mul = field_tables(q)
    out = np.zeros((d.shape[0], G.shape[1]), dtype=np.int64)
    for i in range(G.shape[0]):
        out = add[out, mul[d[:, i : i + 1], G[i]]]
    return out


def _digits(values: Array, k: int, q: int) -> Array:
    """Base-``q`` digits of ``values``, most significant first, shape (N, k)."""
    return np.stack([(values // q ** (k - 1 - i)) % q for i in range(k)], axis=1)


#: Candidate matrices :func:`parity_matrix` compares.
CODE_CANDIDATES = 8
#: Codes with more codewords than this are not searched (the first candidate is taken).
SEARCH_LIMIT = 1 << 21


@lru_cache(maxsize=32)
def parity_matrix(k: int, n: int, n_classes: int) -> Array:
    """The code's parity matrix ``G``, shape (k, n - k), integer entries in ``0 .. C-1``.

    Candidate ``t`` (``0 .. CODE_CANDIDATES - 1``) fills ``G`` row-major from the generator
    ``x_{s+1} = 6364136223846793005 x_s + 1442695040888963407 mod 2^64`` (Knuth's MMIX linear
    congruential generator), ``x_0 = CODE_SEED + 7919 k + 104729 n + 1299709 C + 15485863 t``, entry
    ``s`` being ``A[(x_{s+1} >> 33) mod |A|]`` for the alphabet ``A``: every symbol for ``C = 2``,
    the non-zero ones for a field, every symbol for the integers mod a ``C`` that is no prime power.
    The code is the candidate with the largest minimum distance between codewords (fewest pairs at
    that distance on a tie; :func:`minimum_distance`), when it has at most :data:`SEARCH_LIMIT`
    codewords. Fixed and the same in any language, so that a sender built elsewhere sends the same
    code.
    """
    C = int(n_classes)
    if C == 2:
        alphabet = [0, 1]
    elif _prime_power(C) is not None:
        alphabet = list(range(1, C))
    else:
        alphabet = list(range(C))
    mask = (1 << 64) - 1
    best: tuple[tuple[int, int], Array] | None = None
    for t in range(CODE_CANDIDATES):
        x = (CODE_SEED + 7919 * k + 104729 * n + 1299709 * C + 15485863 * t) & mask
        entries = np.empty(k * (n - k), dtype=np.int64)
        for s in range(entries.size):
            x = (6364136223846793005 * x + 1442695040888963407) & mask
            entries[s] = alphabet[(x >> 33) % len(alphabet)]
        G = entries.reshape(k, n - k)
        if C**k > SEARCH_LIMIT or n == k:
            return _read_only(G)
        score = minimum_distance(G, C)
        key = (score[0], -score[1])
        if best is None or key > best[0]:
            best = (key, G)
    assert best is not None
    return _read_only(best[1])


def minimum_distance(G: Array, n_classes: int) -> tuple[int, int]:
    """The minimum distance of the code of parity matrix ``G`` (k, n - k) over all ``C^k`` data words, and how many
    non-zero codewords have that weight (the code is linear, so a distance between codewords is a weight)."""
    C, k = int(n_classes), G.shape[0]
    best, count = G.shape[0] + G.shape[1] + 1, 0
    for start in range(1, C**k, 1 << 16):  # in chunks of 65536 data words: bounded memory
        d = _digits(np.arange(start, min(start + (1 << 16), C**k), dtype=np.int64), k, C)
        w = (d != 0).sum(axis=1) + (_parity(d, G, C) != 0).sum(axis=1)
        low = int(w.min())
        if low < best:
            best, count = low, 0
        if low == best:
            count += int((w == low).sum())
    return best, count


def _encode(values: Array, n_bytes: int, n_classes: int, n: int) -> Array:
    """The codewords of block values, shape (len(values), n): their data digits, then the parity."""
    C, k = int(n_classes), data_digits(n_bytes, n_classes)
    d = _digits(np.asarray(values, dtype=np.int64), k, C)
    return np.concatenate([d, _parity(d, parity_matrix(k, n, C), C)], axis=1)


def encode_block(value: int, n_bytes: int, n_classes: int, rate: float) -> tuple[int, ...]:
    """The ``n`` symbols (class indices) of one block of value ``0 <= value < 256^n_bytes``."""
    if not 0 <= int(value) < 256 ** int(n_bytes):
        raise InputError(f"value: expected 0 .. {256 ** int(n_bytes) - 1} for {n_bytes} bytes, got {value}")
    n = block_length(n_bytes, n_classes, rate)
    return tuple(int(s) for s in _encode(np.array([int(value)]), n_bytes, n_classes, n)[0])


@lru_cache(maxsize=8)
def _codewords(n_bytes: int, n_classes: int, n: int) -> Array:
    """Every value's codeword, shape (256^n_bytes, n), int16 (the table the soft decoding scores)."""
    return _read_only(_encode(np.arange(256**n_bytes), n_bytes, n_classes, n).astype(np.int16))


def text_from_bytes(data: Sequence[int | None]) -> str:
    """UTF-8 text of bytes with every unknown byte (``None``) as U+FFFD."""
    parts: list[str] = []
    run = bytearray()
    for b in data:
        if b is None:
            parts.append(run.decode("utf-8", errors="replace") + "\ufffd")
            run = bytearray()
        else:
            run.append(b)
    parts.append(run.decode("utf-8", errors="replace"))
    return "".join(parts)


def symbol_positions(n_bytes: int, n_classes: int, rate: float) -> list[list[int]]:
    """Per block, the message positions of its symbols: the blocks interleaved symbol by symbol.

    Position ``0, 1, ...`` carries symbol 0 of block 0, symbol 0 of block 1, ..., then symbol 1 of
    each block, and so on, a block that has run out of symbols (the shorter last one) skipped. A
    stretch of weak symbols (the receiver at a poor viewpoint for a while) is thus shared by every
    block instead of erasing one; a one-block text is sent in order.
    """
    lengths = [block_length(b, n_classes, rate) for b in block_sizes(n_bytes)]
    out: list[list[int]] = [[] for _ in lengths]
    position = 0
    for j in range(max(lengths)):
        for blk, n in enumerate(lengths):
            if j < n:
                out[blk].append(position)
                position += 1
    return out


def encode_text(text: str, n_classes: int, rate: float = DEFAULT_CODE_RATE) -> tuple[int, ...]:
    """The symbols of ``text`` coded at ``rate``: its UTF-8 bytes block by block, interleaved (module docstring).

    Raises
    ------
    InputError
        An empty text, fewer than 2 classes, a rate outside (0, 1].
    """
    if not isinstance(text, str) or not text:
        raise InputError(f"text: expected a non-empty text, got {short_repr(text)}")
    rate = check_code_rate(rate)
    data = text.encode("utf-8")
    out = [0] * coded_length(len(data), n_classes, rate)
    i = 0
    for b, positions in zip(block_sizes(len(data)), symbol_positions(len(data), n_classes, rate), strict=True):
        for p, s in zip(
            positions, encode_block(int.from_bytes(data[i : i + b], "big"), b, n_classes, rate), strict=True
        ):
            out[p] = s
        i += b
    return tuple(out)


@dataclass(frozen=True)
class BlockDecoding:
    """The soft decoding of one block.

    Attributes
    ----------
    positions : tuple of int
        Message positions of the block's symbols (:func:`symbol_positions`).
    n_bytes : int
    value : int
        The most probable value (``0 .. 256^n_bytes - 1``).
    probability : float
        Its posterior probability.
    decided : bool
        ``probability > threshold`` (as a symbol's class must be above it); an undecided block is erased.
    """

    positions: tuple[int, ...]
    n_bytes: int
    value: int
    probability: float
    decided: bool

    @property
    def data(self) -> list[int | None]:
        """The block's bytes, ``None`` for each when erased."""
        if not self.decided:
            return [None] * self.n_bytes
        return list(int(self.value).to_bytes(self.n_bytes, "big"))


def decode_block(
    posteriors: Array, n_bytes: int, n_classes: int, threshold: float = DECISION_THRESHOLD,
    positions: Sequence[int] | None = None,
) -> BlockDecoding:  # fmt: skip
    """The posterior over one block's values from its symbols' class probabilities (module docstring).

    Parameters
    ----------
    posteriors : ndarray, shape (n, C)
        Each of the block's symbols' class probabilities at its end, in the block's order (rows
        need not sum to 1: likelihoods do).
    n_bytes : int
    n_classes : int
    threshold : float
    positions : sequence of int, optional
        The symbols' positions in the message, recorded in the result (default ``0 .. n - 1``).

    Raises
    ------
    InputError
        ``posteriors`` of the wrong shape, or with an entry that is negative or not finite.
    """
    P = np.asarray(posteriors, dtype=float)
    C, n = int(n_classes), P.shape[0] if P.ndim == 2 else -1
    at = tuple(range(max(n, 0))) if positions is None else tuple(int(p) for p in positions)
    where = f"block at symbol {at[0] + 1}" if at else "block"
    if P.ndim != 2 or P.shape[1] != C or n < data_digits(n_bytes, C) or len(at) != n:
        raise InputError(f"posteriors: expected shape (n >= {data_digits(n_bytes, C)}, {C}), got {P.shape} ({where})")
    if not np.all(np.isfinite(P)) or np.any(P < 0):
        raise InputError(f"posteriors: entries must be finite and >= 0 ({where})")
    lp = np.log(np.maximum(P / np.maximum(P.sum(axis=1, keepdims=True), 1e-300), PROBABILITY_FLOOR))
    table = _codewords(int(n_bytes), C, n)
    rows = np.arange(n)
    score = np.concatenate(  # (256^b,) log-likelihood of every value, eq. above; in chunks: bounded memory
        [lp[rows, table[i : i + 8192]].sum(axis=1) for i in range(0, table.shape[0], 8192)]
    )
    best = int(score.argmax())
    p = 1.0 / float(np.exp(score - score[best]).sum())
    return BlockDecoding(at, int(n_bytes), best, p, bool(above_threshold(p, threshold)))


def decode_text(
    posteriors: Sequence[Array] | Array, n_classes: int, rate: float = DEFAULT_CODE_RATE,
    threshold: float = DECISION_THRESHOLD,
) -> tuple[str, list[BlockDecoding]]:  # fmt: skip
    """The text of a coded message from every symbol's class probabilities, and its blocks.

    Parameters
    ----------
    posteriors : ndarray, shape (N, C)
        Per symbol of the message, in the order sent (``N`` = :func:`coded_length` of the
        text), its class probabilities at its end.
    n_classes : int
    rate : float
    threshold : float
        A block whose most probable value is less probable is erased: its bytes print as U+FFFD.

    Raises
    ------
    InputError
        ``N`` no coded text's length, or malformed probabilities.
    """
    P = np.asarray(posteriors, dtype=float)
    if P.ndim != 2:
        raise InputError(f"posteriors: expected shape (N, {n_classes}), got {P.shape}")
    n_bytes = bytes_for_symbols(P.shape[0], n_classes, rate)
    blocks = [
        decode_block(P[positions], b, n_classes, threshold, positions=positions)
        for b, positions in zip(block_sizes(n_bytes), symbol_positions(n_bytes, n_classes, rate), strict=True)
    ]
    return text_from_bytes([x for blk in blocks for x in blk.data]), blocks


# ----------------------------------------------------------------------------- uncoded text <-> symbols


def digits_per_byte(n_classes: int) -> int:
    """Base-``C`` digits needed for one byte: the smallest ``D`` with ``C ** D >= 256``."""
    return data_digits(1, n_classes)


def text_to_symbols(text: str, n_classes: int) -> tuple[int, ...]:
    """The symbols (class indices) that send ``text``: its UTF-8 bytes in base ``C``, most significant digit first.

    Raises
    ------
    InputError
        An empty text, or fewer than 2 classes.
    """
    if not isinstance(text, str) or not text:
        raise InputError(f"text: expected a non-empty text, got {short_repr(text)}")
    C, D = int(n_classes), digits_per_byte(n_classes)
    out: list[int] = []
    for byte in text.encode("utf-8"):
        out += [(byte // C ** (D - 1 - i)) % C for i in range(D)]
    return tuple(out)


def bytes_from_symbols(symbols: Sequence[int | None], n_classes: int) -> list[int | None]:
    """The bytes of decoded symbols (``None`` = erased); a byte with an erased digit, or above 255, is ``None``.

    Trailing symbols that do not fill a byte are ignored.
    """
    C, D = int(n_classes), digits_per_byte(n_classes)
    out: list[int | None] = []
    for i in range(0, len(symbols) - D + 1, D):
        group = symbols[i : i + D]
        if any(s is None for s in group):
            out.append(None)
            continue
        value = sum(int(s) * C ** (D - 1 - j) for j, s in enumerate(group))  # type: ignore[arg-type]
        out.append(value if value < 256 else None)
    return out


def text_from_symbols(symbols: Sequence[int | None], n_classes: int) -> str:
    """The text of decoded symbols: UTF-8 with every unknown byte (erased or out of range) as U+FFFD."""
    return text_from_bytes(bytes_from_symbols(symbols, n_classes))
