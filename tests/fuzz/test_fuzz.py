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
        # Retries of empty and broken replies go again at once (backoff 0): what is fuzzed
        # is what the run makes of the replies, not how long the client waits between them.
        options = EvalOptions(
            dataset=written.root, method="vlm", out=out, vlm="openai:fuzz",
            base_url=server.url, use_cache=False, progress=False, concurrency=2,
            backoff_base_s=0.0,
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


# ----------------------------------------------------------------------------- the live loop


def _live_argv(args: fz.LiveArgs, tmp: Path) -> list[str]:
    """The command line of ``args``, its placeholders made real under ``tmp``."""
    video_fifo = tmp / "video.fifo"
    if not video_fifo.exists():
        os.mkfifo(video_fifo)
    subst = {"VIDEO_FIFO": str(video_fifo), "OUT": str(tmp / "out.jsonl"),
             "MISSING": str(tmp / "missing"), "TMP": str(tmp)}  # fmt: skip

    def real(text: str) -> str:
        for key, value in subst.items():
            text = text.replace(key, value)
        return text

    argv = ["live", "--method", "random", "--record", str(tmp / "rec"), "--max-seconds", "0.6",
            f"--source={real(args.source)}", f"--sink={real(args.sink)}",
            f"--budget-ms={args.budget_ms}", f"--command-hz={args.command_hz}",
            f"--frame-size={args.frame_size}"]  # fmt: skip
    if args.instruction is not None:
        argv.append(f"--instruction={args.instruction}")
    if args.instruction_file is not None:
        argv.append(f"--instruction-file={fz.write_instruction_file(tmp, args.instruction_file)}")
    return argv


@FUZZ
@given(args=fz.live_args())
def test_live_on_random_inputs(args):
    """agrivln live with drawn flags (FIFOs, /dev/zero, sparse 300 MB files, absurd budgets
    and rates, missing sources and sinks): it never hangs or prints a traceback; a refused
    input exits 2 with an `error:` sentence before anything is recorded; a run that goes
    ends with a stop; nothing outside its folder is touched."""
    from typer.testing import CliRunner

    from agrivln.cli import app

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        outside = root / "outside"
        outside.mkdir()
        (outside / "keep.txt").write_text("untouched")
        before = snapshot(outside)
        argv = _live_argv(args, root)
        with Bounds():
            result = CliRunner().invoke(app, argv, catch_exceptions=False)
        assert "Traceback" not in result.output
        assert result.exit_code in (0, 2), (argv, result.output)
        if result.exit_code == 2:
            assert "rror" in result.output, (argv, result.output)  # error: ... / Error: ...
            assert not (root / "rec" / "live.json").exists(), argv
        else:
            commands = [json.loads(x) for x in (root / "out.jsonl").read_text().splitlines()]
            assert commands[0]["cause"] == "start" and commands[-1]["cause"] == "end"
        assert snapshot(outside) == before


@FUZZ
@given(script=fz.receiver_script(), hz=st.sampled_from([0.0, 1.0, 10.0, 50.0]))
def test_live_against_receivers_that_refuse_stall_or_drop(script, hz):
    """A robot's HTTP receiver that accepts, refuses (503), hangs up or stalls past the
    client's timeout, in a drawn order: the run ends in bounded time with its record; what the
    sink says it delivered is what the receiver accepted; no [FORWARD] is sent after its
    expiry; and the run fails (command_failures) exactly when the rule says so."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "live"))
    from live_kit import CommandServer, TimedModel, step_reply, write_video

    from agrivln.agents import make_agent
    from agrivln.live import MAX_FAILED_SHARE, LiveOptions, run_live

    with tempfile.TemporaryDirectory() as tmp:
        video = write_video(Path(tmp) / "cam.mp4", frames=40, fps=10.0)
        model = TimedModel([step_reply(a) for a in ("[FORWARD]", "[STOP]", "[LEFT ROTATE]")])
        policy = lambda i, c: script[i % len(script)]  # noqa: E731
        with CommandServer(policy, stall_s=2.5) as server, Bounds():
            summary = run_live(
                LiveOptions(source=str(video), method="vlm", sink=server.url,
                            record=Path(tmp) / "rec", instruction="go", max_seconds=1.2,
                            frame_size="160x90", command_hz=hz, handle_signals=False),
                agent=make_agent("vlm", vlm=model), log=open(os.devnull, "w"),  # noqa: SIM115
            )  # fmt: skip
        (report,) = summary.sinks
        accepted = [a.command for a in server.log if a.outcome == "ok"]
        assert report["delivered"] == len({c["seq"] for c in accepted})
        assert report["sends"] >= len(server.log) - 1  # a stalled request may be unanswered
        for arrival in server.log:
            if arrival.outcome == "ok" and arrival.command["action"] == "[FORWARD]":
                # Sent before its expiry: it arrives at most one delivery after it.
                assert arrival.unix_s < arrival.command["expires_unix_time_s"] + 0.1
        fails = (
            report["delivered"] == 0
            or not report["final_delivered"]
            or report["failed"] / max(report["sends"], 1) > MAX_FAILED_SHARE
        )
        assert bool(summary.command_failures) == fails, (report, summary.command_failures)
        if report["final_delivered"]:
            assert accepted[-1]["stop"] and accepted[-1]["cause"] == "end"
        assert (Path(tmp) / "rec" / "live.json").is_file()
