"""The fuzzing suite: random and adversarial datasets, replies and run folders.

For each drawn example: ``data check`` (``check_dataset``), ``eval`` (``run_eval`` against
the local chat server on 127.0.0.1, replies drawn too), ``report`` (the tables) and
``view`` (the site) run on what was written, and the suite asserts that

- no exception escapes (what a command would print as a traceback); a run folder that cannot
  be read is a ``RunFolderError`` naming its manifest;
- every problem of a hostile episode names its file, inside that episode's folder;
- every good episode is loaded, and scored by ``eval``;
- no file outside the output folder is created, changed or removed;
- memory (peak RSS growth) and time stay within bounds.

The size is set by ``AGRIVLN_FUZZ_EXAMPLES`` (default 6, for CI); ``benchmarks/fuzz.py`` runs
the same properties longer.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))
import strategies as fz

from agrivln.data import check_dataset
from agrivln.evaluation import EvalOptions, RunFolderError, run_eval
from agrivln.protocol import ProtocolConfig
from agrivln.report import build_tables, load_run, render_markdown, render_site
from chat_server import ChatServer, Fault, Reply

EXAMPLES = int(os.environ.get("AGRIVLN_FUZZ_EXAMPLES", "6"))
TIME_BOUND_S = float(os.environ.get("AGRIVLN_FUZZ_TIME_S", "120"))
MEMORY_BOUND_MIB = 600
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=os.environ.get("AGRIVLN_FUZZ_RANDOM") is None,
    database=None,
)
A2A = ProtocolConfig.preset("a2a")


def snapshot(*folders: Path) -> dict[str, tuple]:
    """Every entry under ``folders``: kind, size, mtime and (for files) a content hash."""
    out: dict[str, tuple] = {}
    for folder in folders:
        for dirpath, dirnames, filenames in os.walk(folder):
            for name in dirnames + filenames:
                path = Path(dirpath) / name
                info = path.lstat()
                digest = None
                if path.is_file() and not path.is_symlink():
                    digest = hashlib.sha1(path.read_bytes()).hexdigest()
                out[str(path)] = (info.st_mode, info.st_size, info.st_mtime_ns, digest)
    return out


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class Bounds:
    """Time and peak-memory growth of one command."""

    def __enter__(self) -> Bounds:
        self.t0, self.m0 = time.monotonic(), peak_rss_mib()
        return self

    def __exit__(self, *exc: object) -> None:
        elapsed, grown = time.monotonic() - self.t0, peak_rss_mib() - self.m0
        assert elapsed < TIME_BOUND_S, f"took {elapsed:.0f} s"
        assert grown < MEMORY_BOUND_MIB, f"peak RSS grew by {grown:.0f} MiB"


@pytest.fixture(scope="module")
def server():
    with ChatServer(hang_s=5) as srv:
        yield srv


def _inside(path: Path, folder: Path) -> bool:
    # Lexically: a problem names the frame's own path, even when it links to /dev/zero.
    return Path(os.path.abspath(path)).is_relative_to(os.path.abspath(folder))


def _check_problems(written: fz.WrittenDataset, dataset) -> None:
    ids = {e.id for e in dataset.episodes}
    assert set(written.good) <= ids, dataset.problems
    for problem in dataset.errors:
        assert problem.file is not None, problem
        assert _inside(problem.file, written.root), problem
        assert str(problem)  # a sentence
    for eid, kind in written.hostile.items():
        if kind in ("info_random_json", "label_random_json"):
            continue  # random JSON may happen to be a valid file
        assert eid in dataset.skipped, (eid, kind, [str(p) for p in dataset.problems])
        mine = [p for p in dataset.errors if p.episode == eid]
        assert mine and all(_inside(p.file, written.root / eid) for p in mine), (eid, kind)


@FUZZ
@given(specs=fz.dataset_specs())
def test_data_check_on_random_datasets(specs):
    """data check: good episodes load; each hostile one is skipped with named problems."""
    with tempfile.TemporaryDirectory() as tmp:
        written = fz.write_dataset(Path(tmp) / "ds", specs)
        before = snapshot(Path(tmp))
        with Bounds():
            dataset = check_dataset(written.root, config=A2A)
        _check_problems(written, dataset)
        assert snapshot(Path(tmp)) == before


def _responder(replies):
    state = {"i": 0}

    def answer(request):
        state["i"] += 1
        item = replies[state["i"] % len(replies)]
        if isinstance(item, tuple):
            return Fault.endless(item[1])
        return Reply(item)

    return answer


@FUZZ
@given(
    specs=fz.dataset_specs(max_good=2, max_hostile=2),
    replies=st.lists(fz.model_reply(), min_size=1, max_size=4),
)
def test_eval_on_random_datasets_and_replies(server, specs, replies):
    """eval: every good episode is scored whatever the replies; nothing outside --out is
    touched; the records stay bounded."""
    server.reset()
    server.hang_s = 5
    server.responder = _responder(replies)
    with tempfile.TemporaryDirectory() as tmp:
        written = fz.write_dataset(Path(tmp) / "ds", specs)
        outside = Path(tmp) / "outside"
        outside.mkdir()
        (outside / "keep.txt").write_text("untouched")
        before = snapshot(written.root, outside)
        out = Path(tmp) / "run"
        options = EvalOptions(
            dataset=written.root, method="vlm", out=out, vlm="openai:fuzz",
            base_url=server.url, use_cache=False, progress=False, concurrency=2,
        )  # fmt: skip
        os.environ["OPENAI_API_KEY"] = "fuzz-key"
        with Bounds():
            summary = run_eval(options, log=open(os.devnull, "w"))  # noqa: SIM115
        rows = {
            json.loads(x)["episode"]: json.loads(x)
            for x in (out / "results.jsonl").read_text().splitlines()
        }
        for eid in written.good:
            assert rows[eid]["error"] is None and rows[eid]["sr"] is not None, rows[eid]
        assert summary.selected >= len(written.good)
        for record in (out / "episodes").glob("*.json"):
            assert record.stat().st_size < 5_000_000, record
        assert snapshot(written.root, outside) == before
        assert {p.name for p in Path(tmp).iterdir()} == {"ds", "outside", "run"}


@pytest.fixture(scope="module")
def base_run(tmp_path_factory, server):
    """One real run folder (two scored episodes) that each example copies and damages."""
    server.reset()
    server.responder = lambda r: "<action>[FORWARD]</action>"
    root = tmp_path_factory.mktemp("fuzz-run")
    written = fz.write_dataset(
        root / "ds",
        [fz.EpisodeSpec(f"farm_{i}", [("[FORWARD]", 0.0, 2.0), ("[STOP]", 2.0, 3.0)], "go", 2.0)
         for i in (1, 2)],
    )  # fmt: skip
    os.environ["OPENAI_API_KEY"] = "fuzz-key"
    options = EvalOptions(dataset=written.root, method="vlm", out=root / "run", vlm="openai:fuzz",
                          base_url=server.url, use_cache=False, progress=False)  # fmt: skip
    run_eval(options, log=open(os.devnull, "w"))  # noqa: SIM115
    return root / "run"


@FUZZ
@given(
    mutations=st.lists(fz.record_mutation(), max_size=4),
    lines=st.lists(fz.results_line(), max_size=4),
    manifest=st.one_of(st.none(), fz.manifest_text()),
)
def test_report_and_view_on_damaged_run_folders(base_run, mutations, lines, manifest):
    """report and view of a run folder with damaged records, lines and manifest: tables and
    a site, or a RunFolderError naming manifest.json; nothing outside is touched."""
    import shutil

    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        shutil.copytree(base_run, run)
        records = sorted((run / "episodes").glob("*.json"))
        for k, (where, value) in enumerate(mutations):
            path = records[k % len(records)]
            try:
                path.write_text(
                    fz.mutate_record(path.read_text(), where, value),
                    encoding="utf-8",
                    errors="surrogatepass",
                )
            except (ValueError, IndexError, TypeError, RecursionError):
                path.write_text(value, encoding="utf-8", errors="surrogatepass")
        with (run / "results.jsonl").open("a", encoding="utf-8", errors="surrogatepass") as fh:
            for line in lines:
                fh.write(line + "\n")
        if manifest is not None:
            (run / "manifest.json").write_bytes(manifest)
        dataset = Path(json.loads((base_run / "manifest.json").read_text())["dataset"]["path"])
        before = snapshot(dataset)
        for step in ("report", "view"):
            with Bounds():
                try:
                    if step == "report":
                        render_markdown(build_tables([load_run(run)]), by="all")
                    else:
                        render_site(run, Path(tmp) / "site")
                except RunFolderError as exc:
                    assert "manifest.json" in str(exc)
        assert snapshot(dataset) == before
        assert {p.name for p in Path(tmp).iterdir()} <= {"run", "site"}
