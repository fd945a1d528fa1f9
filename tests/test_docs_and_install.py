"""What a newcomer meets: the README's Python example and the architecture page's code run, the
documentation site builds with ``--strict``, and a (non-editable) install adds only
``hdd_rro_env`` to site-packages, from which a shipped agent evaluates by name."""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_python_example_runs(tmp_path):
    readme = (ROOT / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", readme, re.S).group(1)
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "3σ PES" in out.stdout and "Thum better on" in out.stdout


def test_the_architecture_pages_code_blocks_run_in_order(tmp_path):
    page = (ROOT / "docs" / "architecture.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", page, re.S)
    assert len(blocks) >= 3
    out = subprocess.run([sys.executable, "-c", "\n".join(blocks)], cwd=tmp_path, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    without, filtered = (re.search(rf"PES at 700 Hz and 2 kHz {w} the group filter: \[([\d.]+) +([\d.]+)\]", out.stdout)
                         for w in ("without", "with"))
    assert float(filtered.group(1)) < 0.2 * float(without.group(1))  # the filter takes the 700 Hz line down
    assert "'scale', 'scale', 'scale', 'scale'" in out.stdout and "5 grid points" in out.stdout


def test_the_site_builds_strictly_and_works_opened_from_disk(tmp_path):
    from html.parser import HTMLParser
    from urllib.parse import unquote, urlsplit

    site = tmp_path / "site"
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(site)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert out.returncode == 0, out.stdout + out.stderr

    class Links(HTMLParser):
        def __init__(self):
            super().__init__()
            self.nav, self.images = [], []

        def handle_starttag(self, tag, attrs):
            a = dict(attrs)
            if tag == "a" and "md-nav__link" in (a.get("class") or "") and a.get("href"):
                self.nav.append(a["href"])
            if tag == "img" and a.get("src"):
                self.images.append(a["src"])

    referenced = set()
    pages = [p for p in site.rglob("*.html") if p.name != "404.html"]
    for page in pages:
        links = Links()
        links.feed(page.read_text())
        assert links.nav, page
        for href in links.nav:  # from file:// a folder link shows a listing: every link is a page
            path = urlsplit(href).path
            if path:
                assert path.endswith(".html") and (page.parent / unquote(path)).resolve().is_file(), (page, href)
        referenced |= {(page.parent / unquote(src)).resolve() for src in links.images if not src.startswith("http")}
    figures = {p.resolve() for p in site.glob("*.png")}
    assert figures and not figures - referenced, sorted(p.name for p in figures - referenced)
    assert (site / "search" / "search_index.js").exists()  # the offline plugin: search without a server
    shipped = {p.name for p in (ROOT / "docs").glob("*.png")}
    assert shipped == {p.name for p in figures}


def test_an_install_adds_only_hdd_rro_env_and_its_agents_load_by_name(tmp_path):
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-compile", "--target", str(site),
                    str(ROOT)], check=True, capture_output=True, timeout=600)
    version = importlib.metadata.version("hdd-rro-env")
    assert {p.name for p in site.iterdir()} - {"bin"} == {"hdd_rro_env", f"hdd_rro_env-{version}.dist-info"}
    code = (
        "import importlib.util, json, hdd_rro_env\n"
        "mine = lambda n: (s := importlib.util.find_spec(n)) is not None and 'hdd_rro' in str(s.origin)\n"
        "from hdd_rro_env.cli import main\n"
        "print(json.dumps({'file': hdd_rro_env.__file__, 'agents': mine('agents'), 'baselines': mine('baselines')}))\n"
        "main(['evaluate', '--model', 'follow-ppo-residual-seed0', '--episodes', '2', '--format', 'json'])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                         env={**os.environ, "PYTHONPATH": str(site)})
    assert out.returncode == 0, out.stderr
    first, rest = out.stdout.split("\n", 1)
    info = json.loads(first)
    assert info["file"].startswith(str(site)) and not info["agents"] and not info["baselines"]
    assert json.loads(rest)["episodes"] == 2


def test_zoo_lists_every_shipped_agent_with_its_steps_and_bench_score(capsys, tmp_path):
    from hdd_rro_env.cli import main

    bench = [{"policy": "wu-mfxlms-ppo-seed0", "learned": True, "reference": "afc-paper: afc-mfxlms",
              "diff_vs_ref": -18.6, "diff_vs_ref_ci95": 0.1}]
    (tmp_path / "bench.json").write_text(json.dumps(bench))
    assert main(["zoo", "--format", "json", "--bench", str(tmp_path / "bench.json")]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    members = [m for pop in (ROOT / "agents" / "populations").glob("*/population.json")
               for m in pop.parent.glob("seed*/train.json")]
    assert len(rows) == len(list((ROOT / "agents" / "zoo").glob("*/train.json"))) + len(members)
    assert all(rows[f"{m.parent.parent.name}/{m.parent.name}"]["population"] == m.parent.parent.name for m in members)
    r = rows["wu-mfxlms-ppo-seed0"]
    assert r["env"] == "HDDTrackFollow-v0" and r["compensator"] == "afc-mfxlms" and r["steps"] % 8192 == 0
    assert r["bench_diff_vs_ref"] == -18.6 and rows["follow-sac-seed0"]["bench_diff_vs_ref"] is None


def test_zoo_groups_the_population_members_by_recipe(capsys):
    from hdd_rro_env.agents.load import shipped_populations

    from hdd_rro_env.cli import main

    pops = {p["population"]: p for p in shipped_populations()}
    recipes = {p.parent.name for p in (ROOT / "agents" / "populations").glob("*/population.json")}
    assert set(pops) == recipes
    p = pops["follow-field-ppo-residual"]
    assert p["seeds"] == list(range(10)) and p["scenario"] == "field" and p["action_mode"] == "residual"
    assert p["validation_min"] <= p["validation_median"] <= p["validation_max"] and p["train_cpu_min"] > 0
    assert main(["zoo"]) == 0
    out = capsys.readouterr().out
    assert "| follow-field-ppo-residual | HDDTrackFollow-v0 | field |" in out and "0–9 (10)" in out
    assert "follow-field-ppo-residual/seed3" not in out  # the members are grouped, not listed one by one

