"""Hypothesis strategy of randomly damaged YAML texts, for testing strict loaders.

Reuse it for any file type modarm reads::

    from yaml_mutations import mutated_yaml

    @given(mutated_yaml(VALID_ARM_YAML))
    def test_arm_loader_never_crashes(text): ...
"""
from __future__ import annotations

from hypothesis import strategies as st

# Values and fragments that hit the typical mistakes: wrong kinds, negative numbers,
# nulls, YAML punctuation, tabs, unsafe tags, anchors/aliases, document markers.
PAYLOADS = ("'text'", "abc", "[1, 2]", "-5", "-0.5", "null", "~", "{}", "{a: 1}", "1e3", "true",
            "yes", ":", "\t", "- x", "&a", "*a", "*nowhere", "!!python/object:os.system",
            "!!int abc", "!!binary", '"', "'", "[", "{", "#", "%", "@", "---", "...", "<<: *a",
            "=", "\x00", "2024-01-01", "a: b: c", "? x")


def _indent(line: str) -> str:
    return line[:len(line) - len(line.lstrip(" "))]


def _mutate(text: str, op: str, where: int, payload: str) -> str:
    lines = text.split("\n")
    i = where % len(lines)
    line = lines[i]
    if op == "delete_line":  # deletes a key, or a whole block header
        del lines[i]
    elif op == "unknown_key":
        lines.insert(i, f"{_indent(line)}zz_unknown: 1")
    elif op == "replace_value":
        head, sep, _ = line.partition(": ")
        if not sep:
            head, sep, _ = line.partition("- ")
        lines[i] = head + sep + payload if sep else payload
    elif op == "duplicate_line":
        lines.insert(i, line)
    elif op == "shift_indent":
        lines[i] = ("  " + line) if where % 2 else line[2:]
    elif op == "truncate":
        return text[:where % (len(text) + 1)]
    elif op == "insert":  # raw characters anywhere: a tab, a colon, a quote ...
        pos = where % (len(text) + 1)
        return text[:pos] + payload + text[pos:]
    return "\n".join(lines)


OPERATIONS = ("delete_line", "unknown_key", "replace_value", "duplicate_line", "shift_indent",
              "truncate", "insert")


def mutated_yaml(text: str, max_mutations: int = 3) -> st.SearchStrategy[str]:
    """Strategy of `text` with 1..`max_mutations` random edits applied in turn.

    Parameters
    ----------
    text : str
        A valid YAML document.
    max_mutations : int
        Upper bound on the number of edits per example.
    """
    edit = st.tuples(st.sampled_from(OPERATIONS), st.integers(0, 1 << 16),
                     st.sampled_from(PAYLOADS))

    def run(edits: list[tuple[str, int, str]]) -> str:
        out = text
        for op, where, payload in edits:
            out = _mutate(out, op, where, payload)
        return out

    return st.lists(edit, min_size=1, max_size=max_mutations).map(run)
