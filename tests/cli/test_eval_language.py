"""``agrivln eval`` with the language modules, A2A-MI variants and ``--prompts``, end to end
against the local chat server; and ``agrivln report`` with original against mistaken runs."""

from __future__ import annotations

import base64
import hashlib
import io
import json
import re
from pathlib import Path

import pytest
from PIL import Image
from typer.testing import CliRunner

from agrivln.cli import app
from factory import jpeg_bytes, write_dataset

ORIGINAL = "Walk along the crop row, then turn left at the shed and stop by the red door."


def _timed_dataset(root: Path, episodes: dict[str, dict] | None = None) -> Path:
    """A dataset whose frame at step k is a solid colour with red = 5 k, so the server can
    tell the time of a decision request from its image."""
    write_dataset(root, episodes or {"farm_1": {"instruction": ORIGINAL}})
    for frames in root.glob("*/frames"):
        for path in frames.iterdir():
            m = re.match(r"frame_(\d+)'(\d)\.jpg", path.name)
            step = (int(m.group(1)) * 1000 + int(m.group(2)) * 100) // 200
            path.write_bytes(jpeg_bytes(colour=(5 * step, 40, 40)))
    return root


def _step_of(request) -> int:
    data = base64.b64decode(request.image_urls[0].split(",", 1)[1])
    with Image.open(io.BytesIO(data)) as image:
        return round(image.convert("RGB").getpixel((8, 8))[0] / 5)


def _expert(step: int) -> str:
    t = step * 0.2
    return "[FORWARD]" if t < 3 or 4 <= t < 6 else "[LEFT ROTATE]" if t < 4 else "[STOP]"


class Server:
    """A model that follows the expert unless its subtask list holds ``wrong_word``; it
    answers the translator, the checks and the STL from what it is sent."""

    def __init__(self, wrong_word: str | None = None, correct_to: str | None = None) -> None:
        self.wrong_word = wrong_word
        self.correct_to = correct_to
        self.kinds: list[str] = []

    def __call__(self, request) -> str:
        text = request.text
        if "<spoken_instruction>" in text:
            self.kinds.append("translate")
            spoken = text.split("<spoken_instruction>")[-1].split("</spoken_instruction>")[0]
            return f"<thought>formal</thought><formal_instruction>FORMALLY: {spoken}"
        if "<before_instruction>" in text:  # T-araVLN's own prompt, from --prompts
            self.kinds.append("translate")
            spoken = text.split("<before_instruction>")[-1].split("</before_instruction>")[0]
            return f"<thought> t </thought>\n<after_instruction> AFTER: {spoken.strip()} </after_instruction>"
        if "Does the instruction contain a mistake?" in text:
            self.kinds.append("check_instruction")
            if self.correct_to is not None:
                return (
                    "<thought>The door is red.</thought><mistake>yes</mistake>"
                    f"<corrected_instruction>{self.correct_to}</corrected_instruction>"
                )
            return "<mistake>no</mistake>"
        if "Does the subtask's description contain a mistake?" in text:
            self.kinds.append("check_subtask")
            return "<mistake>no</mistake>"
        if not request.image_urls:
            self.kinds.append("stl")
            instruction = text.rsplit("Instruction: ", 1)[-1].strip()
            return (
                "<thought>one piece</thought><subtask_list>["
                + json.dumps(
                    {
                        "step": 1,
                        "subtask": instruction,
                        "start_condition": "always",
                        "end_condition": "at the door",
                    }
                )
                + "]</subtask_list>"
            )
        self.kinds.append("decision")
        step = _step_of(request)
        if self.wrong_word and self.wrong_word in text:
            return "<action>[RIGHT ROTATE]</action>"
        state = "Subtask NO.1 changes from pending to doing" if step == 0 else ""
        if _expert(step) == "[STOP]":
            state = "Subtask NO.1 changes from doing to done"
        return f"<action>{_expert(step)}</action><state>{state}</state>"


@pytest.fixture
def env(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "test-key")
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)


def _eval(dataset: Path, out: Path, server, method: str, *extra: str):
    args = [
        "eval", "--dataset", str(dataset), "--method", method,
        "--llm", "openai:test-llm", "--vlm", "openai:test-vlm", "--out", str(out),
        "--base-url", server.url, "--no-cache", "--no-progress", "--concurrency", "1", *extra,
    ]  # fmt: skip
    return CliRunner().invoke(app, args, catch_exceptions=False)


def _record(out: Path, episode: str = "farm_1") -> dict:
    return json.loads((out / "episodes" / f"{episode}.json").read_text())


def _manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


def _row(out: Path) -> dict:
    return json.loads((out / "results.jsonl").read_text().splitlines()[0])


def _mi_dataset(tmp_path: Path) -> tuple[Path, dict]:
    src = _timed_dataset(tmp_path / "a2a")
    out = tmp_path / "a2a_mi"
    result = CliRunner().invoke(app, ["data", "mistakes", str(src), "--out", str(out)])
    assert result.exit_code == 0, result.output
    lines = [json.loads(x) for x in (out / "mistakes.jsonl").read_text().splitlines()]
    return out, {x["key"]: x for x in lines}


def test_tara_runs_end_to_end_with_its_own_translator(tmp_path, chat_server, env) -> None:
    """--method tara --translator-llm: the translation reaches the STL, the records keep the
    original, the translation and the thought, and every call is counted and recorded."""
    dataset = _timed_dataset(tmp_path / "a2a")
    server = Server()
    chat_server.responder = server
    out = tmp_path / "tara"
    result = _eval(
        dataset, out, chat_server, "tara", "--translator-llm", "openai:translator",
        "--protocol", "a2a-tara",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    record = _record(out)
    agent = record["agent"]
    assert agent["translation"]["original"] == ORIGINAL
    assert agent["translation"]["translation"] == f"FORMALLY: {ORIGINAL}"
    assert agent["translation"]["thought"] == "formal"
    assert record["subtask_list"][0]["subtask"] == f"FORMALLY: {ORIGINAL}"
    translate = next(r for r in chat_server.requests if "<spoken_instruction>" in r.text)
    assert translate.body["model"] == "translator"
    manifest = _manifest(out)
    assert manifest["models"]["translator"] == "openai:translator"
    assert "translate" in manifest["prompt_hashes"]
    assert manifest["protocol"]["name"] == "a2a-tara"
    assert _row(out)["model_calls"] == chat_server.request_count
    assert _row(out)["sr"] == 1
    assert "published numbers were measured under --protocol a2a-tara" not in result.output
    plain = _eval(dataset, tmp_path / "tara-a2a", chat_server, "tara")
    assert plain.exit_code == 0
    assert "published numbers were measured under --protocol a2a-tara" in plain.output
    wasted = _eval(
        dataset, tmp_path / "x", chat_server, "agrivln", "--translator-llm", "openai:t"
    )  # fmt: skip
    assert wasted.exit_code == 2 and "--translator-llm is used by --method tara" in wasted.output


def test_imac_on_a_mistaken_variant_corrects_it_at_step_0(tmp_path, chat_server, env) -> None:
    """--method imac --instruction MIa: the agent is given the variant, its check with frame 0
    restores the original, the run succeeds; every step's check is in the step's record."""
    dataset, changes = _mi_dataset(tmp_path)
    mistaken = json.loads((dataset / "farm_1" / "info.json").read_text())["MIa"]
    server = Server(wrong_word=changes["MIa"]["after"], correct_to=ORIGINAL)
    chat_server.responder = server
    out = tmp_path / "imac-MIa"
    result = _eval(dataset, out, chat_server, "imac", "--instruction", "MIa")
    assert result.exit_code == 0, result.output
    assert _manifest(out)["config"]["instruction"] == "MIa"
    record = _record(out)
    assert record["instruction"] == mistaken
    check = record["agent"]["mistake_check"]
    assert check["instruction"]["correction"] == ORIGINAL
    assert check["corrections"][0] == {
        "step": 0, "target": "instruction", "before": mistaken, "after": ORIGINAL,
    }  # fmt: skip
    assert all(s["extra"]["mistake_check"]["verdict"] == "no mistake" for s in record["steps"])
    assert all(s["usage"]["input_tokens"] > 0 for s in record["steps"])
    assert server.kinds.count("check_subtask") == len(record["steps"])
    assert _row(out)["sr"] == 1 and _row(out)["model_calls"] == chat_server.request_count


def test_report_shows_original_against_mistaken_side_by_side(tmp_path, chat_server, env) -> None:
    """agrivln on the original and on MIa, imac on MIa; the report's A2A-MI table puts the
    original and the variant of one setting in one row with the drop in SR."""
    dataset, changes = _mi_dataset(tmp_path)
    wrong = changes["MIa"]["after"]
    runs = {}
    for name, method, extra, correct in (
        ("agrivln", "agrivln", (), None),
        ("agrivln-MIa", "agrivln", ("--instruction", "MIa"), None),
        ("imac-MIa", "imac", ("--instruction", "MIa"), ORIGINAL),
    ):
        chat_server.reset()
        chat_server.responder = Server(wrong_word=wrong, correct_to=correct)
        runs[name] = tmp_path / name
        result = _eval(dataset, runs[name], chat_server, method, *extra)
        assert result.exit_code == 0, result.output
    assert [_row(runs[n])["sr"] for n in runs] == [1, 0, 1]
    report = CliRunner().invoke(app, ["report", *map(str, runs.values()), "--format", "json"])
    assert report.exit_code == 0, report.output
    tables = {t["key"]: t for t in json.loads(report.output)["tables"]}
    table = tables["instruction"]
    heads = [f"{c['group']}|{c['name']}" for c in table["columns"]]
    assert heads[:3] == ["|runs", "|method", "|models"]
    rows = {r[1]["text"]: r for r in table["rows"]}
    agrivln_row = rows["agrivln"]
    assert agrivln_row[0]["text"] == "agrivln, agrivln-MIa"
    assert agrivln_row[heads.index("original|SR")]["value"] == 1.0
    assert agrivln_row[heads.index("MIa (adjective)|SR")]["value"] == 0.0
    assert agrivln_row[heads.index("MIa (adjective)|ΔSR")]["text"] == "-1.00"
    imac_row = rows["imac"]
    assert imac_row[heads.index("original|SR")]["text"] == "-"
    assert imac_row[heads.index("MIa (adjective)|SR")]["value"] == 1.0
    md = CliRunner().invoke(app, ["report", *map(str, runs.values())]).output
    assert "Original against mistaken instructions (A2A-MI)" in md
    assert "agrivln [MIa]" in md  # the comparison table tells the runs apart


def test_both_modules_combine_through_agent_options(tmp_path, chat_server, env) -> None:
    """--agent-option translate=true --agent-option mistake_check=true on agrivln: check, then
    translate, then STL; all three kinds of call are made and recorded."""
    dataset = _timed_dataset(tmp_path / "a2a")
    server = Server()
    chat_server.responder = server
    out = tmp_path / "both"
    result = _eval(
        dataset, out, chat_server, "agrivln",
        "--agent-option", "translate=true", "--agent-option", "mistake_check=true",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert server.kinds[:3] == ["check_instruction", "translate", "stl"]
    agent = _record(out)["agent"]
    assert agent["translation"]["used"] and agent["mistake_check"]["step_checks"] > 0
    assert _manifest(out)["config"]["agent_options"] == {"translate": True, "mistake_check": True}
    assert {"translate", "check_instruction", "check_subtask"} <= set(
        _manifest(out)["prompt_hashes"]
    )


def test_prompts_folder_swaps_a_prompt_and_the_manifest_has_its_hash(
    tmp_path, chat_server, env
) -> None:
    """--prompts DIR: the server gets the user's STL text; the manifest holds its hash; a bad
    folder is refused before any request."""
    dataset = _timed_dataset(tmp_path / "a2a")
    folder = tmp_path / "paper-prompts"
    folder.mkdir()
    text = "#: version: paper\n=== user ===\nPAPER STL PROMPT.\nInstruction: ${instruction}\n"
    (folder / "stl.txt").write_text(text, encoding="utf-8")
    chat_server.responder = Server()
    out = tmp_path / "mine"
    result = _eval(dataset, out, chat_server, "agrivln", "--prompts", str(folder))
    assert result.exit_code == 0, result.output
    assert any("PAPER STL PROMPT." in r.text for r in chat_server.requests)
    manifest = _manifest(out)
    assert manifest["prompt_hashes"]["stl"] == hashlib.sha256(text.encode()).hexdigest()
    assert _record(out)["agent"]["prompt_hashes"]["stl"] == manifest["prompt_hashes"]["stl"]
    chat_server.reset()
    (folder / "decision.txt").write_text("#: version: 1\n=== user ===\nno list\n")
    bad = _eval(dataset, tmp_path / "bad", chat_server, "agrivln", "--prompts", str(folder))
    assert bad.exit_code == 2
    assert "placeholder(s) ${subtask_list} missing" in bad.output
    assert chat_server.request_count == 0


def test_the_authors_translator_prompt_from_a_folder_is_read_and_used(
    tmp_path, chat_server, env
) -> None:
    """--prompts DIR with a translate.txt in T-araVLN's form (<before_instruction> in,
    <after_instruction> out): the translation is read and is what the Subtask List is built
    from; before, such a run kept the original instruction and said nothing."""
    dataset = _timed_dataset(tmp_path / "a2a")
    folder = tmp_path / "tara-prompts"
    folder.mkdir()
    text = (
        "#: version: authors\n=== system ===\nTranslate; answer <thought> then "
        "<after_instruction>.\n=== user ===\n<before_instruction> ${instruction} "
        "</before_instruction>\n"
    )
    (folder / "translate.txt").write_text(text, encoding="utf-8")
    server = Server()
    chat_server.responder = server
    out = tmp_path / "tara-authors"
    result = _eval(dataset, out, chat_server, "tara", "--prompts", str(folder))
    assert result.exit_code == 0, result.output
    record = _record(out)
    assert record["agent"]["translation"]["translation"] == f"AFTER: {ORIGINAL}"
    assert record["subtask_list"][0]["subtask"] == f"AFTER: {ORIGINAL}"
    assert record["agent"]["replies"] == {"translate": {"read": 1, "unreadable": 0}}
    hashes = _manifest(out)["prompt_hashes"]
    assert hashes["translate"] == hashlib.sha256(text.encode()).hexdigest()


def test_a_prompt_whose_replies_cannot_be_read_makes_the_run_say_so_and_fail(
    tmp_path, chat_server, env
) -> None:
    """A translate.txt that asks for a tag no reader knows: every translation is unreadable,
    the first step notes it, the summary counts it, and the run exits 1 with one sentence
    naming the prompt's file and the tags the reader knows. IMAC's checks alike."""
    dataset = _timed_dataset(tmp_path / "a2a", {"farm_1": {"instruction": ORIGINAL},
                                                "farm_2": {"instruction": ORIGINAL}})  # fmt: skip
    folder = tmp_path / "odd"
    folder.mkdir()
    text = "#: version: odd\n=== user ===\nRewrite into <plan>: ${instruction}\n"
    (folder / "translate.txt").write_text(text, encoding="utf-8")
    server = Server()

    def responder(request):
        if "Rewrite into <plan>" in request.text:
            return "<thought>ok</thought><plan>Walk to the door.</plan>"
        if "contain a mistake?" in request.text:
            return "<verdict_json>{}</verdict_json>"
        return server(request)

    chat_server.responder = responder
    out = tmp_path / "odd-run"
    result = _eval(dataset, out, chat_server, "tara", "--prompts", str(folder))
    assert result.exit_code == 1, result.output
    assert "replies no reader could read: translate 2 of 2" in result.output
    sentence = (
        f"error: the replies to the prompt translate ({folder / 'translate.txt'}) could not be "
        "read in 2 of 2 calls: its reader knows the tags <formal_instruction>, "
        "<after_instruction>, so the prompt must ask for them"
    )
    assert sentence in result.output
    record = _record(out)
    assert record["agent"]["translation"]["used"] is False
    assert record["steps"][0]["notes"][0].startswith("translation unusable")
    assert _row(out)["sr"] == 1  # the episodes themselves ran and were scored
    # The shipped prompt with replies in a tag no reader knows: the same, for IMAC's checks.
    chat_server.reset()
    chat_server.responder = responder
    imac = _eval(dataset, tmp_path / "imac", chat_server, "imac")
    assert imac.exit_code == 1, imac.output
    assert "error: the replies to the prompt check_instruction (shipped) could not be read in " \
        "2 of 2 calls" in imac.output  # fmt: skip
    assert "the prompt check_subtask (shipped)" in imac.output
    # Readable replies: exit 0, no count printed.
    chat_server.reset()
    chat_server.responder = Server()
    fine = _eval(dataset, tmp_path / "fine", chat_server, "imac")
    assert fine.exit_code == 0 and "no reader could read" not in fine.output


def test_instruction_variants_are_checked_and_recorded(tmp_path, chat_server, env) -> None:
    """An episode without the variant, or an unknown variant, is refused before any request;
    a run folder made with one variant does not resume with another."""
    dataset, _changes = _mi_dataset(tmp_path)
    info = dataset / "farm_1" / "info.json"
    data = json.loads(info.read_text())
    chat_server.responder = Server()
    ok = _eval(dataset, tmp_path / "v", chat_server, "agrivln", "--instruction", "MIv")
    assert ok.exit_code == 0, ok.output
    again = _eval(dataset, tmp_path / "v", chat_server, "agrivln", "--instruction", "MIn")
    assert again.exit_code == 2 and "config.instruction" in again.output
    chat_server.reset()
    unknown = _eval(dataset, tmp_path / "u", chat_server, "agrivln", "--instruction", "MIx")
    assert unknown.exit_code == 2 and "MIa, MIn, MIv" in unknown.output
    del data["MIv"]
    info.write_text(json.dumps(data))
    missing = _eval(dataset, tmp_path / "m", chat_server, "agrivln", "--instruction", "MIv")
    assert missing.exit_code == 2
    assert "farm_1" in missing.output and "agrivln data mistakes" in missing.output
    assert chat_server.request_count == 0


def test_episodes_without_the_variant_are_left_out_and_counted_not_refused(
    tmp_path, chat_server, env
) -> None:
    """--instruction MIv on a selection where one episode lacks MIv: the others run, the one
    without is recorded in the manifest's no_variant (exit 0); the report compares original
    and MIv on the common set and says one episode is left out for lack of the variant."""
    src = _timed_dataset(
        tmp_path / "a2a",
        {"farm_1": {"instruction": ORIGINAL}, "farm_2": {"instruction": ORIGINAL}},
    )
    dataset = tmp_path / "a2a_mi"
    made = CliRunner().invoke(app, ["data", "mistakes", str(src), "--out", str(dataset)])
    assert made.exit_code == 0, made.output
    info = dataset / "farm_2" / "info.json"
    data = json.loads(info.read_text())
    del data["MIv"]
    info.unlink()  # a hard link to nothing else: write a file of its own
    info.write_text(json.dumps(data))
    chat_server.responder = Server(wrong_word="turn right at the shed")  # MIv: left -> right
    original = tmp_path / "orig"
    assert _eval(dataset, original, chat_server, "agrivln").exit_code == 0
    mistaken = tmp_path / "miv"
    result = _eval(dataset, mistaken, chat_server, "agrivln", "--instruction", "MIv")
    assert result.exit_code == 0, result.output
    assert "1 of 2 selected episode(s) have no 'MIv' in info.json (farm_2): not run" in (
        result.output
    )
    assert _manifest(mistaken)["no_variant"] == [
        {"episode": "farm_2", "problem": "info.json has no 'MIv'"}
    ]
    assert [json.loads(x)["episode"] for x in (mistaken / "results.jsonl").read_text().splitlines()] \
        == ["farm_1"]  # fmt: skip
    report = CliRunner().invoke(app, ["report", str(original), str(mistaken), "--format", "json"])
    assert report.exit_code == 0, report.output
    table = {t["key"]: t for t in json.loads(report.output)["tables"]}["instruction"]
    heads = [f"{c['group']}|{c['name']}" for c in table["columns"]]
    (row,) = table["rows"]
    assert row[heads.index("original|N")]["value"] == 2
    assert row[heads.index("MIv (verb)|N")]["value"] == 1
    assert row[heads.index("MIv (verb)|left out")]["text"] == "1 (1 no variant)"
    assert row[heads.index("MIv (verb)|SR")]["value"] == 0.0
    assert row[heads.index("MIv (verb)|ΔSR")]["text"] == "-1.00"  # on farm_1 alone


def test_a_folder_made_before_a_setting_existed_resumes_with_its_default(
    tmp_path, chat_server, env
) -> None:
    """A manifest without config.instruction / config.prompts (an older folder) resumes as
    the default original instruction, and refuses a variant."""
    dataset, _changes = _mi_dataset(tmp_path)
    chat_server.responder = Server()
    out = tmp_path / "old"
    assert _eval(dataset, out, chat_server, "agrivln").exit_code == 0
    manifest = _manifest(out)
    assert manifest["config"]["instruction"] == "instruction"
    del manifest["config"]["instruction"], manifest["config"]["prompts"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    again = _eval(dataset, out, chat_server, "agrivln")
    assert again.exit_code == 0, again.output
    variant = _eval(dataset, out, chat_server, "agrivln", "--instruction", "MIa")
    assert variant.exit_code == 2
    assert 'config.instruction: "instruction" -> "MIa"' in variant.output
