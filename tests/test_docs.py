"""The docs stay true to the repository: links resolve, file references exist, the record
columns documented in docs/io.md are the code's, and the pandas recipe runs."""
import glob
import os
import re

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = [os.path.join(ROOT, "README.md")] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def anchors(path):
    text = open(path, encoding="utf-8").read()
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # no headings inside code blocks
    return {slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", text, flags=re.M)}


def links(path):
    text = open(path, encoding="utf-8").read()
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return [m.group(1) for m in LINK.finditer(text)]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: os.path.relpath(p, ROOT))
def test_relative_links_resolve(page):
    bad = []
    for target in links(page):
        if re.match(r"^[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        full = os.path.normpath(os.path.join(os.path.dirname(page), path)) if path else page
        if not full.startswith(ROOT + os.sep):
            bad.append(f"{target}: outside the repository")
        elif not os.path.exists(full):
            bad.append(f"{target}: no such file")
        elif anchor and full.endswith(".md") and anchor not in anchors(full):
            bad.append(f"{target}: no heading #{anchor}")
    assert not bad, f"{os.path.relpath(page, ROOT)}: " + "; ".join(bad)


def test_mentioned_doc_pages_exist():
    """Plain-text mentions like docs/io.md in the code and the docs name real files."""
    sources = PAGES + glob.glob(os.path.join(ROOT, "quasistatic", "**", "*.py"), recursive=True)
    missing = set()
    for src in sources:
        for m in re.finditer(r"\bdocs/([\w\-]+\.md)", open(src, encoding="utf-8").read()):
            if not os.path.exists(os.path.join(ROOT, "docs", m.group(1))):
                missing.add((os.path.relpath(src, ROOT), m.group(0)))
    assert not missing


@pytest.mark.parametrize("page", PAGES, ids=lambda p: os.path.relpath(p, ROOT))
def test_no_paths_outside_the_repository(page):
    """``../somewhere`` in a page must be a path of the repository a reader of a clone has."""
    text = open(page, encoding="utf-8").read()
    bad = []
    for m in re.finditer(r"`(\.\./[^`\s]*)`", text):
        full = os.path.normpath(os.path.join(os.path.dirname(page), m.group(1)))
        if not (full.startswith(ROOT + os.sep) and os.path.exists(full)):
            bad.append(m.group(1))
    assert not bad


def documented_columns(section_title):
    """First-column names of the markdown table under a heading of docs/io.md."""
    text = open(os.path.join(ROOT, "docs", "io.md"), encoding="utf-8").read()
    part = text.split(section_title, 1)[1]
    table = re.search(r"((?:^\|.*\|[ \t]*\n)+)", part, flags=re.M).group(1)
    names = set()
    for row in table.splitlines()[2:]:  # past the header and the --- row
        names |= set(re.findall(r"`([^`]+)`", row.split("|")[1]))
    return names


def test_io_md_documents_every_record_column():
    from quasistatic.severing import RECORD_DTYPE
    from quasistatic.shear import SHEAR_DTYPE

    assert documented_columns("### The record: one row per event") == set(RECORD_DTYPE.names)
    assert documented_columns("## An incremental-shear run") == set(SHEAR_DTYPE.names)
    from quasistatic.shear import MODE_DTYPE

    assert documented_columns("### Other modes") == set(MODE_DTYPE.names)


def test_pandas_recipe(tmp_path):
    pd = pytest.importorskip("pandas")
    import quasistatic as qs

    out = tmp_path / "run.h5"
    res = qs.sever(W=8, z0=4.0, gamma=0.2, kappa=1e-4, c=0.0, z_min=3.5, record_dz=0.1,
                   out=str(out), progress=False)
    df = pd.DataFrame(qs.read_run(out)["events"])
    df["solver"] = df["solver"].str.decode("ascii")
    assert len(df) == len(res.records)
    np.testing.assert_array_equal(df["sigma_xy"].to_numpy(), res.records["sigma_xy"])
    assert set(df.loc[df["relaxed"] == 1, "solver"]) <= {"newton", "fire", "fire2", "lbfgs",
                                                         "none"}
