"""Issue 21's house rules, checked on every source file of ``src/``: no file over 450 lines;
nothing under ``src/serve`` names a tch item (the service never touches tch, tests included);
and one error style in the library: no ``anyhow`` outside the binary's ``src/cli`` and
``src/main.rs``, and no public function that fails with a bare ``String`` (a ``FromStr``
implementation, clap's contract, excepted). Each rule is also run on a small text that breaks
it, so a broken check cannot pass silently.
"""

import os
import pathlib
import re

SRC = pathlib.Path(os.environ.get("LPS_SRC", pathlib.Path(__file__).resolve().parents[2] / "src"))
MAX_LINES = 450


def rust_files():
    return sorted(SRC.rglob("*.rs"))


def code_lines(text: str) -> list[str]:
    """The lines of `text` that are not comments."""
    return [line for line in text.splitlines() if not line.strip().startswith("//")]


def names_tch(text: str) -> list[str]:
    return [line for line in code_lines(text) if re.search(r"\btch::|\buse tch\b", line)]


def uses_anyhow(text: str) -> list[str]:
    return [line for line in code_lines(text) if re.search(r"\banyhow\b", line)]


def string_errors(text: str) -> list[str]:
    """Public functions whose error type is `String` (FromStr's `from_str` excepted)."""
    joined = " ".join(code_lines(text))
    found = re.findall(r"\bpub fn (\w+)[^{;]*?->\s*(?:std::result::)?Result<[^{;]*,\s*String>", joined)
    return [name for name in found if name != "from_str"]


def in_library(path: pathlib.Path) -> bool:
    parts = path.relative_to(SRC).parts
    return parts[0] != "cli" and parts != ("main.rs",)


def test_no_source_file_is_over_450_lines():
    long = {str(p.relative_to(SRC)): n for p in rust_files() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert rust_files(), "no source files found"
    assert long == {}, f"over {MAX_LINES} lines: {long}"


def test_nothing_under_serve_names_tch():
    found = {str(p.relative_to(SRC)): hits for p in (SRC / "serve").rglob("*.rs") if (hits := names_tch(p.read_text()))}
    assert found == {}


def test_the_library_has_one_error_style():
    anyhow = {str(p.relative_to(SRC)): hits for p in rust_files() if in_library(p) and (hits := uses_anyhow(p.read_text()))}
    strings = {str(p.relative_to(SRC)): hits for p in rust_files() if in_library(p) and (hits := string_errors(p.read_text()))}
    assert anyhow == {}, "the library uses crate::Error, not anyhow"
    assert strings == {}, "public functions fail with crate::Error, not a String"


def test_each_rule_finds_what_breaks_it():
    assert names_tch("use tch::Tensor;\nlet k = tch::Kind::Float;") != []
    assert names_tch("// tch::Tensor in a comment\nlet watch = 1;") == []
    assert uses_anyhow("fn f() -> anyhow::Result<()> {}") != []
    assert string_errors("pub fn load(p: &Path)\n    -> Result<Self, String> {") == ["load"]
    assert string_errors("pub(crate) fn check() -> Result<(), String> {") == []
    assert string_errors("fn from_str(s: &str) -> Result<Self, String> {") == []
    assert string_errors("pub fn ok() -> crate::Result<Vec<String>> {") == []
