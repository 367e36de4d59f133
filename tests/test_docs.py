"""The user documentation: README.md as a short guide, docs/ whose links resolve, docs/results.md
generated from benchmarks/report/, and no issue numbers in what users read."""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from benchmarks import results_doc

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
USER_DOCS = sorted([README, ROOT / "benchmarks" / "README.md", *(ROOT / "docs").glob("*.md"),
                    *(ROOT / "benchmarks" / "report").glob("*.md")])
LINKED_DOCS = sorted([README, ROOT / "benchmarks" / "README.md", *(ROOT / "docs").glob("*.md")])
ISSUE = re.compile(r"\bissues?\s*#?\d+", re.I)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _prose(path: Path) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    out, fenced = [], False
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.startswith(("```", "~~~")):
            fenced = not fenced
        elif not fenced:
            out.append((n, line))
    return out


def _anchors(path: Path) -> set[str]:
    """The heading anchors GitHub makes for a Markdown file (a repeated heading gets -1, -2, ...)."""
    seen: dict[str, int] = {}
    for _, line in _prose(path):
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*$", line)
        if m:
            s = results_doc.slug(m.group(1))
            seen[s] = seen.get(s, -1) + 1
            if seen[s]:
                seen[f"{s}-{seen[s]}"] = 0
    return set(seen)


def _readme_block(lang: str) -> str:
    m = re.search(rf"```{lang}\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    assert m, f"README.md: no ```{lang} block"
    return m.group(1)


def test_results_page_is_what_the_script_makes_from_the_report():
    page = ROOT / "docs" / "results.md"
    assert page.is_file(), "docs/results.md is missing; run python -m benchmarks.results_doc"
    assert page.read_text(encoding="utf-8") == results_doc.render(), \
        "docs/results.md differs from benchmarks/report/*.md; run python -m benchmarks.results_doc"
    assert results_doc.HEADER in page.read_text(encoding="utf-8").splitlines()[:5]


def test_results_page_follows_a_changed_report_file(tmp_path):
    """The page is made from the report's files: a changed figure changes the page, a link to another
    report file becomes a link to its section, and other links are rewritten for docs/."""
    report, page = tmp_path / "benchmarks" / "report", tmp_path / "docs" / "results.md"
    report.mkdir(parents=True)
    (tmp_path / "docs").mkdir()
    (report / "views.md").write_text("# Views\n\n## Speed\n\n38.1 views/s; see [the codebook](codebook.md#size)\n")
    (report / "codebook.md").write_text("# Codebooks\n\n![plot](plot.png) and [a doc](../../docs/x.md)\n")
    text = results_doc.render(report, page)
    assert "## Views" in text and "### Speed" in text and "38.1 views/s" in text
    assert text.index("## Views") < text.index("## Codebooks")        # ORDER: views before codebook
    assert "[the codebook](#size)" in text
    assert "![plot](../benchmarks/report/plot.png)" in text and "[a doc](x.md)" in text
    (report / "views.md").write_text("# Views\n\n## Speed\n\n40.0 views/s\n")
    assert "40.0 views/s" in results_doc.render(report, page) and "38.1" not in results_doc.render(report, page)


def test_results_script_runs_as_a_module_and_as_a_file():
    import subprocess
    import sys
    for cmd in ([sys.executable, "-m", "benchmarks.results_doc", "--check"],
                [sys.executable, "benchmarks/results_doc.py", "--check"]):
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, f"{' '.join(cmd)}: {r.stdout}{r.stderr}"
        assert "up to date" in r.stdout


def test_readme_is_a_short_guide():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines; at most 300 (move the rest to docs/)"
    first = "\n".join(lines[:60])
    for what, text in (("the demo", "detect demo --out"), ("a codebook of your meshes", "codebook build --models"),
                       ("one RGB-D frame", "detect run --codebook"), ("--rgb", "--rgb"), ("--depth", "--depth"),
                       ("--K", "--K"), ("the Python API", "from detect import Detector")):
        assert text in first, f"README.md's first screen (60 lines) does not show {what} ({text!r})"
    assert "![Detections on a real LM-O frame](docs/images/lmo_frame.png)" in lines


def test_readme_test_command_is_the_one_ci_runs():
    """CI (.ci/run) runs the README's test command: setup, then pytest with the same arguments (CI may
    add only reporting options, -r...)."""
    cmds = [c for c in re.findall(r"^(bash \.ci/setup && .*pytest.*)$", _readme_block("bash"), re.M)]
    assert len(cmds) == 1, f"README.md: expected one test command, found {cmds}"
    setup, test = [shlex.split(p) for p in cmds[0].split("&&")]
    run = [shlex.split(line) for line in (ROOT / ".ci" / "run").read_text().splitlines()
           if line.strip() and not line.lstrip().startswith("#")]
    assert setup in run, f".ci/run does not run {' '.join(setup)!r}"
    pytest_lines = [[a for a in line if not re.match(r"^-r\w+$", a)] for line in run if "pytest" in line]
    assert pytest_lines == [test], f".ci/run runs {pytest_lines}, the README {test}"


def test_readme_python_snippet_compiles_and_its_imports_exist():
    code = _readme_block("python")
    compile(code, "README.md", "exec")
    imports = re.findall(r"^((?:from \w+ )?import [\w, ]+)", code, re.M)
    assert any("from detect import" in i for i in imports) and any("from codebook import" in i for i in imports)
    for statement in imports:
        try:
            exec(statement, {})
        except ImportError as exc:
            pytest.fail(f"README.md: {statement!r} fails: {exc}")


def _broken_links(doc: Path) -> list[str]:
    """Relative links and images of ``doc`` whose file is missing, or whose #heading its file lacks."""
    bad = []
    for n, line in _prose(doc):
        for target in LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):
                continue                                   # http:, https:, mailto:
            path, _, frag = target.partition("#")
            dest = (doc.parent / path).resolve() if path else doc
            if not dest.exists():
                bad.append(f"line {n}: {target}: no such file {dest}")
            elif frag and dest.suffix == ".md" and frag not in _anchors(dest):
                bad.append(f"line {n}: {target}: {dest.name} has no heading #{frag}")
    return bad


@pytest.mark.parametrize("doc", LINKED_DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(doc):
    bad = _broken_links(doc)
    assert not bad, f"{doc.relative_to(ROOT)}:\n" + "\n".join(bad)


def test_link_check_finds_a_missing_file_and_a_missing_heading(tmp_path):
    (tmp_path / "b.md").write_text("# B\n\n## Known limits\n\n## Known limits\n")
    (tmp_path / "a.md").write_text("[ok](b.md#known-limits-1) [file](c.md) ![img](x.png) [head](b.md#limits)\n"
                                   "```\n[in code](nowhere.md)\n```\n[web](https://example.org/x.md)\n")
    bad = _broken_links(tmp_path / "a.md")
    assert len(bad) == 3 and "c.md" in bad[0] and "x.png" in bad[1] and "#limits" in bad[2], bad


@pytest.mark.parametrize("doc", USER_DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_issue_numbers_in_user_docs(doc):
    hits = [f"line {n}: {line.strip()}" for n, line in
            enumerate(doc.read_text(encoding="utf-8").splitlines(), 1) if ISSUE.search(line)]
    assert not hits, f"{doc.relative_to(ROOT)} names issue numbers; say what is meant instead:\n" + "\n".join(hits)


def test_issue_number_check_finds_the_forms_used():
    for text in ("since issue 12 the file", "targets (issue 13)", "Issue 24 added", "issues 10 and 11", "issue #9"):
        assert ISSUE.search(text), text
    for text in ("a known issue", "tissue 12 mm", "the 12 issues"):
        assert not ISSUE.search(text), text
