"""The 27 arrangements: names, parsing, C3 and mirror maps, degenerate orbits."""
import pytest

from modarm.errors import ConfigError
from modarm.physics.arrangements import all_arrangements, lookup, parse


def test_counts_and_mirror_classes():
    arrs = all_arrangements()
    assert len(arrs) == 27 and len({a.name for a in arrs}) == 27
    assert sum(a.self_mirror for a in arrs) == 7
    pairs = {frozenset((a.name, a.mirror().name)) for a in arrs if not a.self_mirror}
    assert len(pairs) == 10
    assert all(a.mirror().mirror() == a for a in arrs)
    assert all(a.c3() == a for a in arrs)


def test_canonical_names_and_paper_spellings():
    opt = parse("(A11 A21, A12 C22)")
    assert opt.muscles == (("A11", "A21"), ("B11", "B21"), ("C11", "C21"),
                           ("A12", "C22"), ("B12", "A22"), ("C12", "B22"))
    assert opt.mirror().name == "(A11 B21, A12 A22)"
    assert parse("(A2^2 A1^2, A2^1 C1^1)").name == "(A11 B21, A12 A22)"
    assert parse("(A_1^1 A_2^1, A_1^2 C_2^2)") == opt
    assert parse("(A12 C22, A11 A21)") == opt          # orbit order
    assert parse("(B22 A12, A21 A11)") != opt           # B22-A12 is another orbit
    assert parse("(A_1^1 C_2^1, A_2^2 C_1^2)").self_mirror  # the paper's example, typo mended


def test_degenerate_orbits():
    arrs = all_arrangements()
    fully = [a.name for a in arrs if a.degenerate]
    assert fully == ["(A11 A12, A21 A22)"]
    partly = [a.name for a in arrs if any(o.degenerate for o in a.orbits) and not a.degenerate]
    assert len(partly) == 4


@pytest.mark.parametrize("text,match", [
    ("(A11 A21)", r"cannot read '\(A11 A21\)' as an arrangement: expected two muscles"),
    ("(A11 B11, A12 C22)", r"is not one of the 27 arrangements: A11-B11 joins two vertices of one layer"),
    ("(A11 A21, A11 C22)", r"is not one of the 27 arrangements: the two orbits do not form a partition"),
    ("(D11 A21, A12 C22)", r"cannot read"),
])
def test_bad_names(text, match):
    with pytest.raises(ConfigError, match=match):
        lookup(text)


from hypothesis import given, settings
from hypothesis import strategies as st


def _spell(vertex: str, style: str) -> str:
    x, j, i = vertex
    return {"modarm": vertex, "paper": f"{x}{j}^{i}", "latex": f"{x}_{j}^{i}",
            "braced": f"{x}_{{{j}}}^{{{i}}}"}[style]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(all_arrangements()), st.integers(0, 2), st.booleans(), st.lists(st.booleans(), min_size=2, max_size=2),
       st.sampled_from(["modarm", "paper", "latex", "braced"]), st.sampled_from([" ", "  ", "\t"]))
def test_any_spelling_parses_back(arr, letter_shift, swap_orbits, swap_ends, style, gap):
    """Every muscle of an orbit names it, in any order and notation."""
    muscles = []
    for orbit, swap in zip(arr.orbits, swap_ends):
        a, b = orbit.muscles[letter_shift]       # any of the three C3-related muscles
        muscles.append((b, a) if swap else (a, b))
    if swap_orbits:
        muscles.reverse()
    text = "(" + ", ".join(gap.join(_spell(v, style) for v in m) for m in muscles) + ")"
    assert parse(text) == arr
    assert parse(arr.name).name == arr.name
