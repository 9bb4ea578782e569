"""The documentation stays true to the code: its Python examples run, the generated
registered-algorithms page covers the registry, Sphinx roles in docstrings become links, every
page is in the site's navigation.

The site itself is built with ``mkdocs build --strict`` in ``.ci/run`` (which also executes the
worked-example notebook); these tests are the parts that run with the test extra alone.
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path
from types import ModuleType

import pytest

from coalform.algorithms import available, get

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SKIP = "<!-- no-test -->"
_BLOCK = re.compile(r"(?P<before>[^\n]*)\n```python\n(?P<code>.*?)\n```", re.DOTALL)


def _python_blocks() -> list[tuple[str, str]]:
    blocks = []
    # the README and the user guide; the design notes (grape.md, adding-an-algorithm.md, ...)
    # show fragments of larger code that are not meant to run on their own
    for page in [ROOT / "README.md", DOCS / "index.md", *sorted((DOCS / "guide").glob("*.md"))]:
        text = page.read_text(encoding="utf-8")
        for i, m in enumerate(_BLOCK.finditer("\n" + text)):
            if m.group("before").strip() != SKIP:
                blocks.append((f"{page.relative_to(ROOT)}#{i}", m.group("code")))
    return blocks


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, DOCS / "hooks" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(("where", "code"), _python_blocks(), ids=[w for w, _ in _python_blocks()])
def test_python_examples_in_the_docs_run(
    where: str, code: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    exec(compile(code, where, "exec"), {"__name__": "__docs__"})


def test_the_docs_have_python_examples() -> None:
    assert len(_python_blocks()) >= 2


def test_registered_algorithms_page_covers_every_algorithm_and_parameter() -> None:
    hook = _load("algorithms_page")
    page = hook.on_page_markdown(f"# t\n\n{hook.MARKER}\n")
    assert hook.MARKER not in page
    for name in available():
        described = get(name).describe()
        assert f"## `{name}` {{ #{name} }}" in page
        section = page.split(f"## `{name}` {{ #{name} }}", 1)[1].split("\n## ", 1)[0]
        for pname, p in described["params"].items():
            assert f"| `{pname}` | `{json.dumps(p['default'])}` |" in section, (name, pname)
    assert hook.on_page_markdown("no marker") == "no marker"


@pytest.mark.extra("docs")
def test_sphinx_roles_become_links_or_code() -> None:
    import griffe

    roles = _load("sphinx_roles")
    loader = griffe.GriffeLoader(
        extensions=griffe.load_extensions(roles.SphinxRoles()), search_paths=[str(ROOT / "src")]
    )
    pkg = loader.load("coalform.pipeline")
    loader.resolve_aliases(implicit=False, external=False)
    roles.SphinxRoles().on_package(pkg=pkg, loader=loader)
    text = " ".join(obj.docstring.value for obj in roles._walk(pkg) if obj.docstring is not None)
    assert ":class:`" not in text and ":func:`" not in text
    assert "[`Algorithm`][coalform.algorithms.base.Algorithm]" in text


def test_every_page_is_in_the_navigation() -> None:
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8").split("\nnav:", 1)[1]
    listed = set(re.findall(r"([\w./-]+\.(?:md|ipynb))\s*$", nav, re.MULTILINE))
    pages = {
        str(p.relative_to(DOCS))
        for p in [*DOCS.rglob("*.md"), *DOCS.rglob("*.ipynb")]
        if "hooks" not in p.parts and ".ipynb_checkpoints" not in p.parts
    }
    assert pages <= listed, sorted(pages - listed)
    assert listed <= pages, sorted(listed - pages)


def test_the_notebook_is_committed_without_outputs() -> None:
    nb = json.loads((DOCS / "examples" / "worked-example.ipynb").read_text(encoding="utf-8"))
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert code and all(not c["outputs"] and c["execution_count"] is None for c in code)


@pytest.mark.extra("docs")
def test_rst_literal_blocks_become_fenced_code() -> None:
    roles = _load("sphinx_roles")
    text = "Intro.\n\nFormat::\n\n    a = 1\n      b\n\n    c\n\nAfter."
    assert roles._literal_blocks(text) == (
        "Intro.\n\nFormat:\n\n```\na = 1\n  b\n\nc\n```\n\nAfter."
    )
    assert roles._literal_blocks("No block::\nhere") == "No block::\nhere"


def test_every_module_has_an_api_page() -> None:
    src = ROOT / "src"
    modules = {
        ".".join(p.relative_to(src).with_suffix("").parts).removesuffix(".__init__")
        for p in (src / "coalform").rglob("*.py")
    }
    # the command line is documented by `coalform --help` and the guide, not as an API
    modules = {m for m in modules if m.rsplit(".", 1)[-1] not in {"cli", "console"}}
    documented = set()
    for page in (DOCS / "api").glob("*.md"):
        documented |= set(re.findall(r"^::: ([\w.]+)", page.read_text(encoding="utf-8"), re.M))
    assert modules <= documented, sorted(modules - documented)


_FORMULA = re.compile(r"\^|\bsum_|_\{|<=|>=|\bfloor\(|\bsqrt\(")
# code spans that are program text (a parameter bound as the code checks it), not formulas
_CODE_NOT_MATH = {"rounds <= max_rounds", "seed >= 0"}


def test_formulas_are_math_not_code_spans() -> None:
    spans = {}
    for page in [*DOCS.glob("*.md"), *(DOCS / "guide").glob("*.md")]:
        text = re.sub(r"\n```.*?\n```", "", page.read_text(encoding="utf-8"), flags=re.S)
        for span in re.findall(r"(?<!`)`([^`\n]+)`(?!`)", text):
            if _FORMULA.search(span) and span not in _CODE_NOT_MATH and " " in span.strip():
                spans.setdefault(page.name, []).append(span)
    assert not spans, spans
    assert "$D_s = \\sum_j n_{j,s}$" in (DOCS / "service-flow.md").read_text(encoding="utf-8")


@pytest.mark.extra("docs")
def test_mathjax_is_served_from_the_docs_extra_not_a_cdn(tmp_path: Path) -> None:
    config = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    assert "pymdownx.arithmatex" in config and "docs/hooks/mathjax.py" in config
    scripts = config.split("extra_javascript:", 1)[1].split("\n\n", 1)[0]
    assert "assets/mathjax/tex-chtml.js" in scripts and "://" not in scripts
    hook = _load("mathjax")
    out = hook.copy_mathjax(tmp_path)
    assert (out / "tex-chtml.js").stat().st_size > 100_000
    assert list((out / "output" / "chtml" / "fonts" / "woff-v2").glob("*.woff"))
    assert (out / "input" / "tex" / "extensions" / "ams.js").exists()
