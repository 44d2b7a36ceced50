"""Coded text (``formats.text_code``): the block code, its arithmetic and the soft decoding."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats import text_code
from fg_motioncomm.formats.text_code import (
    block_length,
    bytes_for_symbols,
    coded_length,
    data_digits,
    decode_block,
    decode_text,
    encode_text,
    field_tables,
    minimum_distance,
    parity_matrix,
)


def _confident(symbols: tuple[int, ...], C: int, p: float = 0.9) -> np.ndarray:
    """Class probabilities putting ``p`` on the class sent."""
    P = np.full((len(symbols), C), (1.0 - p) / (C - 1))
    P[np.arange(len(symbols)), list(symbols)] = p
    return P


@pytest.mark.parametrize("q", [4, 8, 9, 16])
def test_the_tables_of_a_prime_power_are_a_field(q: int) -> None:
    add, mul = field_tables(q)
    e = range(q)
    assert all(add[a, 0] == a and mul[a, 1] == a for a in e)
    assert all(any(mul[a, b] == 1 for b in e) for a in range(1, q)), "a non-zero element without an inverse"
    assert all(any(add[a, b] == 0 for b in e) for a in e)
    for a, b, c in itertools.product(e, repeat=3):
        assert mul[a, add[b, c]] == add[mul[a, b], mul[a, c]]
        assert mul[a, mul[b, c]] == mul[mul[a, b], c] and add[a, add[b, c]] == add[add[a, b], c]
    assert (add == add.T).all() and (mul == mul.T).all()


def test_gf4_and_gf8_are_the_documented_fields() -> None:
    """GF(4) = GF(2)[x] / (x^2 + x + 1), element b1 b0 = b1 x + b0: x x = x + 1, x (x + 1) = 1, (x + 1)^2 = x."""
    add, mul = field_tables(4)
    assert mul.tolist() == [[0, 0, 0, 0], [0, 1, 2, 3], [0, 2, 3, 1], [0, 3, 1, 2]]
    assert add.tolist() == [[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]]  # XOR of the bits
    # GF(8) = GF(2)[x] / (x^3 + x + 1), the first irreducible cubic: x^2 x = x^3 = x + 1, x^2 x^2 = x^2 + x
    _, mul8 = field_tables(8)
    assert mul8[4, 2] == 3 and mul8[4, 4] == 6 and mul8[7, 7] == 3  # (x^2+x+1)^2 = x^4+x^2+1 = x+1


def test_minimum_distance_of_codes_worked_by_hand() -> None:
    # the repetition code 0 0 0 / 1 1 1 / 2 2 2 over GF(3): distance 3, two non-zero codewords at it
    assert minimum_distance(np.array([[1, 1]]), 3) == (3, 2)
    # the binary single parity check of 2 bits: 011, 101 at weight 2, 110 too
    assert minimum_distance(np.array([[1], [1]]), 2) == (2, 3)
    # over GF(4) with parity columns (1, 1) and (1, 2) for data (d0, d1): weight 1 data words give
    # weight 3; d1 = d0 makes the first parity 0 (char. 2) and the second d0 (1 + 2) = 3 d0 != 0
    assert minimum_distance(np.array([[1, 1], [1, 2]]), 4)[0] == 3


def _lcg_parity(k: int, n: int, C: int, t: int) -> np.ndarray:
    """The documented generator of candidate ``t`` (parity_matrix's docstring), for a field of ``C > 2`` elements."""
    x = (text_code.CODE_SEED + 7919 * k + 104729 * n + 1299709 * C + 15485863 * t) % 2**64
    out = []
    for _ in range(k * (n - k)):
        x = (6364136223846793005 * x + 1442695040888963407) % 2**64
        out.append(1 + (x >> 33) % (C - 1))
    return np.array(out).reshape(k, n - k)


def test_hi_is_sent_as_the_documented_code() -> None:
    """'HI' on 3 classes: 18505 = 72 * 256 + 73 in 11 base-3 digits, then its parity mod 3 (one of the candidates)."""
    symbols = encode_text("HI", 3, 1 / 3)
    assert len(symbols) == 33
    value, digits = 18505, []
    for _ in range(11):
        value, r = divmod(value, 3)
        digits.insert(0, r)
    assert list(symbols[:11]) == digits
    candidates = [_lcg_parity(11, 33, 3, t) for t in range(text_code.CODE_CANDIDATES)]
    G = parity_matrix(11, 33, 3)
    assert any((G == c).all() for c in candidates)
    assert list(symbols[11:]) == [int(v) for v in np.array(digits) @ G % 3]


def test_a_for_four_classes_is_the_documented_code_in_gf4() -> None:
    """'A' = 65 = 1 0 0 1 in base 4, then 8 parity digits sum_i d_i G[i, j] in GF(4) (hand table), G a candidate."""
    symbols = encode_text("A", 4, 1 / 3)
    assert symbols[:4] == (1, 0, 0, 1) and len(symbols) == 12
    times = [[0, 0, 0, 0], [0, 1, 2, 3], [0, 2, 3, 1], [0, 3, 1, 2]]
    G = parity_matrix(4, 12, 4)
    candidates = [_lcg_parity(4, 12, 4, t) for t in range(text_code.CODE_CANDIDATES)]
    assert any((G == c).all() for c in candidates)
    parity = []
    for j in range(8):
        acc = 0
        for i, d in enumerate((1, 0, 0, 1)):
            acc ^= times[d][int(G[i, j])]  # addition in GF(4) is XOR
        parity.append(acc)
    assert list(symbols[4:]) == parity


@pytest.mark.parametrize("C", [2, 3, 4, 6, 8, 16])
@pytest.mark.parametrize("text", ["HI", "né!", "A"])
def test_a_coded_text_decodes_to_itself(C: int, text: str) -> None:
    symbols = encode_text(text, C, 1 / 2)
    n_bytes = len(text.encode("utf-8"))
    assert len(symbols) == coded_length(n_bytes, C, 1 / 2) and all(0 <= s < C for s in symbols)
    decoded, blocks = decode_text(_confident(symbols, C), C, 1 / 2)
    assert decoded == text and all(b.decided for b in blocks)
    assert [b.n_bytes for b in blocks] == text_code.block_sizes(n_bytes)


@pytest.mark.parametrize(("rate", "n"), [(0.3, 37), (1 / 7, 77), (2 / 3, 17), (1 / 8, 88), (1.0, 11)])
def test_block_lengths_at_other_rates_and_their_round_trip(rate: float, n: int) -> None:
    """``n = ceil(11 / rate)`` for two bytes on 3 classes (11 / 0.3 = 36.7; 1/7 in floating point still 77)."""
    assert block_length(2, 3, rate) == n
    symbols = encode_text("Hi!", 3, rate)
    assert len(symbols) == n + block_length(1, 3, rate) and bytes_for_symbols(len(symbols), 3, rate) == 3
    assert decode_text(_confident(symbols, 3, 0.999), 3, rate)[0] == "Hi!"  # no parity at rate 1: 0.9^11 < 0.95


def test_erased_symbols_up_to_the_distance_are_recovered_and_more_are_not_all() -> None:
    """With the other symbols right (P = 0.9), the parity fills in any d - 1 symbols of no information."""
    C, rate = 3, 1 / 3
    symbols = encode_text("HI", C, rate)
    d, _ = minimum_distance(parity_matrix(11, 33, C), C)
    assert d >= 6  # the search's pick for 3 classes (8 at present)
    rng = np.random.default_rng(0)
    for _ in range(20):
        P = _confident(symbols, C)
        P[rng.choice(33, size=d - 1, replace=False)] = 1.0 / C
        assert decode_text(P, C, rate)[0] == "HI"
    # every symbol erased: every value equally likely, the block erased
    text, (block,) = decode_text(np.full((33, C), 1.0 / C), C, rate)
    assert text == "\ufffd\ufffd" and not block.decided
    assert block.probability == pytest.approx(1 / 65536)


def test_a_confidently_wrong_symbol_is_outvoted_but_many_leaning_wrong_are_not_trusted() -> None:
    C, rate = 3, 1 / 3
    symbols = encode_text("HI", C, rate)
    P = _confident(symbols, C, 0.8)
    P[4] = np.full(C, 0.01)
    P[4, (symbols[4] + 1) % C] = 0.98  # sure of a wrong class
    assert decode_text(P, C, rate)[0] == "HI"
    P = _confident(symbols, C, 0.6)
    P[4] = np.full(C, 0.01)
    P[4, (symbols[4] + 1) % C] = 0.98  # the others too little sure to outvote it with 95 %: erased, not wrong
    text, (block,) = decode_text(P, C, rate)
    assert text == "\ufffd\ufffd" and block.value == 18505 and 0.5 < block.probability < 0.95
    # the data digits of another value at P = 0.6, the parity uninformative: no block may be decided
    other = encode_text("HJ", C, rate)
    Q = np.full((33, C), 1.0 / C)
    Q[:11] = _confident(other[:11], C, 0.6)
    block = decode_block(Q, 2, C)
    assert not block.decided and block.probability < 0.95


def test_blocks_are_interleaved_so_that_a_burst_of_weak_symbols_is_shared() -> None:
    """'Hello': blocks of 2, 2 and 1 bytes (33, 33 and 18 symbols on 3 classes at rate 1/3), sent in turn."""
    positions = text_code.symbol_positions(5, 3, 1 / 3)
    assert [len(p) for p in positions] == [33, 33, 18]
    assert positions[0][:3] == [0, 3, 6] and positions[2][:2] == [2, 5]
    assert positions[2][-1] == 3 * 17 + 2 and positions[0][18:20] == [54, 56]  # the short block done: two left
    assert sorted(sum(positions, [])) == list(range(84))
    symbols = encode_text("Hello", 3, 1 / 3)
    P = _confident(symbols, 3)
    P[:21] = 1.0 / 3  # 21 symbols in a row tell nothing: 7 of each block, under its distance
    text, blocks = decode_text(P, 3, 1 / 3)
    assert text == "Hello" and [b.positions for b in blocks] == [tuple(p) for p in positions]
    # the same burst within one block, sent in order, would have taken 21 of its 33 symbols
    assert not decode_block(
        np.vstack([np.full((21, 3), 1 / 3), _confident(symbols, 3)[positions[0][21:]]]), 2, 3
    ).decided


def test_lengths_and_bad_input() -> None:
    for n_bytes in range(1, 8):
        for C in (2, 3, 8):
            assert bytes_for_symbols(coded_length(n_bytes, C, 1 / 3), C, 1 / 3) == n_bytes
    assert data_digits(2, 3) == 11 and data_digits(1, 3) == 6 and data_digits(2, 16) == 4
    assert block_length(2, 3, 1 / 3) == 33 and block_length(2, 3, 1.0) == 11
    with pytest.raises(InputError, match="symbols: 5 symbols are no coded text"):
        bytes_for_symbols(5, 3, 1 / 3)
    with pytest.raises(InputError, match=r"code_rate: expected a number in \[1/8, 1\], got 0.0"):
        encode_text("HI", 3, 0.0)
    with pytest.raises(InputError, match=r"code_rate: expected a number in \[1/8, 1\], got 0.1"):
        encode_text("HI", 3, 0.1)  # below 1/8: tables of hundreds of MB for 2 classes
    with pytest.raises(InputError, match="symbols: a coded text has at least one symbol, got 0"):
        decode_text(np.zeros((0, 3)), 3)
    for n_bytes in range(1, 6):
        for rate in (0.3, 1 / 2, 2 / 3, 1.0):
            assert bytes_for_symbols(coded_length(n_bytes, 6, rate), 6, rate) == n_bytes
    with pytest.raises(InputError, match="text: expected a non-empty text"):
        encode_text("", 3)
    with pytest.raises(InputError, match=r"posteriors: expected shape \(n >= 11, 3\)"):
        decode_block(np.full((10, 3), 1 / 3), 2, 3)
    bad = np.full((33, 3), 1 / 3)
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="posteriors: entries must be finite"):
        decode_block(bad, 2, 3)
