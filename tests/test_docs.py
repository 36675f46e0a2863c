"""The project stands alone: every citation of the design brief or of the source method in the
sources and notes resolves to an anchor in docs/ (docs/DESIGN.md sections, docs/METHOD.md
sections, equations and figures)."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SKIP_DIRS = {".git", ".venv", "results", "__pycache__", ".pytest_cache", "build"}

BARE_DESIGN = re.compile(r"(?<![\w/.])DESIGN\.md")
SEED_CITATION = re.compile(r"\b[Tt]he seed\b|\b[Ss]eed(?:'s)?(?:\s+(?:eqs?\b|eq\.|equations?\b|figs?\b|fig\.|sections?\b"
                           r"|1\.\d)|,\s*(?:below|algorithm|eq|fig))")
DESIGN_REF = re.compile(r"DESIGN\.md,?\s+(?:sections?\s+)?(\d+)(?:\s*-\s*(\d+))?")
METHOD_ITEM = re.compile(r"\b(eqs?\.?|figs?\.|sections?)\s*\(?(1(?:\.\d+)+)\)?(?:ff)?(?:\s*-\s*\(?(1(?:\.\d+)+)\)?)?")
NUMBER = re.compile(r"(?<![\w.])1\.(\d+)(?![\d.]*\d*e)(?!\.\d)")


def _sources():
    for path in sorted(ROOT.rglob("*")):
        if (path.suffix in (".py", ".md", ".ipynb") and path.name != Path(__file__).name
                and not SKIP_DIRS & set(path.relative_to(ROOT).parts)):
            yield path


def _design_sections() -> set[str]:
    return set(re.findall(r"^## (\d+)\.", (DOCS / "DESIGN.md").read_text(), re.M))


def _method_anchors() -> dict[str, set[str]]:
    text = (DOCS / "METHOD.md").read_text()
    return {"eq": set(re.findall(r"\\tag\{(1\.\d+)\}", text)),
            "fig": set(re.findall(r"\*\*Fig\. (1\.\d+)\*\*", text)),
            "section": set(re.findall(r"^## (1\.\d+)\b", text, re.M))}


def _expand(first: str, last: str | None) -> list[str]:
    if last is None:
        return [first]
    a, b = int(first.split(".")[1]), int(last.split(".")[1])
    return [f"1.{k}" for k in range(a, b + 1)]


def _kind(word: str) -> str:
    return "eq" if word.startswith("eq") else ("fig" if word.startswith("fig") else "section")


def _unresolved_method(line: str, start: int, anchors) -> list[str]:
    bad = []
    for m in METHOD_ITEM.finditer(line, start):
        kind = _kind(m.group(1))
        for num in _expand(m.group(2), m.group(3)):
            if num not in anchors[kind]:
                bad.append(f"{kind} {num}")
    return bad


def test_docs_exist_with_anchors():
    anchors = _method_anchors()
    assert {f"1.{k}" for k in range(1, 27)} <= anchors["eq"], "every numbered equation of the source"
    assert {f"1.{k}" for k in range(1, 12)} <= anchors["fig"]
    assert {"1.1", "1.2", "1.3"} <= anchors["section"]
    assert {str(k) for k in range(1, 9)} <= _design_sections()


def test_every_citation_resolves():
    anchors, sections = _method_anchors(), _design_sections()
    problems = []
    for path in _sources():
        rel = path.relative_to(ROOT)
        in_docs = rel.parts[0] == "docs"
        for no, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            where = f"{rel}:{no}"
            if not in_docs and BARE_DESIGN.search(line):
                problems.append(f"{where}: 'DESIGN.md' is not in the repository, cite docs/DESIGN.md")
            if SEED_CITATION.search(line):
                problems.append(f"{where}: cites 'the seed'; cite docs/METHOD.md (eq. (1.x), fig. 1.x, section 1.3)")
            for m in DESIGN_REF.finditer(line):
                for k in _expand_int(m.group(1), m.group(2)):
                    if k not in sections:
                        problems.append(f"{where}: docs/DESIGN.md has no section {k}")
            pos = line.find("METHOD.md")
            if pos >= 0 and path.name != "METHOD.md":
                problems += [f"{where}: docs/METHOD.md has no {b}" for b in _unresolved_method(line, pos, anchors)]
            if rel == Path("docs/DESIGN.md"):
                for m in NUMBER.finditer(line):
                    num = f"1.{m.group(1)}"
                    if not any(num in a for a in anchors.values()):
                        problems.append(f"{where}: {num} is no equation, figure or section of docs/METHOD.md")
    assert not problems, "\n".join(problems)


def _expand_int(first: str, last: str | None) -> list[str]:
    return [str(k) for k in range(int(first), int(last or first) + 1)]


@pytest.mark.parametrize("line, n_bad", [("DESIGN.md 5", 1), ("docs/DESIGN.md 5", 0), ("the seed's fig. 1.8", 1),
                                         ("seed eq. 1.26", 1), ("rng = default_rng(seed)", 0), ("seed=3", 0),
                                         ("over 40 seeds", 0), ("(seed fig. 1.11)", 1),
                                         ("default_rng(seed + rank)", 0), ("Seed equation numbers", 1)])
def test_patterns(line, n_bad):
    bad = bool(BARE_DESIGN.search(line)) + bool(SEED_CITATION.search(line))
    assert bad == n_bad


def test_unresolved_method_reference_is_found():
    anchors = _method_anchors()
    assert _unresolved_method("docs/METHOD.md eq. (1.27), fig. 1.8", 0, anchors) == ["eq 1.27"]
    assert _unresolved_method("docs/METHOD.md eqs. (1.21)-(1.25), fig. 1.12", 0, anchors) == ["fig 1.12"]
