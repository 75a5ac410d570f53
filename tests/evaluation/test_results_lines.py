"""The results.jsonl lines the runner writes, checked against RESULT_KEYS and the records.

The report tests build their own rows; this checks the line the runner really writes: it
holds exactly :data:`agrivln.evaluation.RESULT_KEYS` (a line that dropped
``output_tokens`` or ``instruction_words`` passed the suite before), and every value is the
one of its episode record (the score, the usage, the episode's facts).
"""

from __future__ import annotations

import json

import eval_testkit as kit

from agrivln.data import load_dataset
from agrivln.evaluation import RESULT_KEYS, RunStore, evaluate
from agrivln.protocol import SCORE_KEYS, ProtocolConfig


def test_every_line_holds_the_result_keys_and_its_records_values(tmp_path):
    """Each line: keys == RESULT_KEYS; values equal the record's (and the dataset's)."""
    root = kit.write_varied_dataset(tmp_path / "ds")
    ds = load_dataset(root, config=ProtocolConfig())
    store = RunStore(tmp_path / "run")
    evaluate(ds, kit.TimeAgent, store=store, manifest=kit.manifest(ds, root), progress=False)
    lines = [json.loads(x) for x in (tmp_path / "run" / "results.jsonl").read_text().splitlines()]
    assert len(lines) == len(ds.episodes)
    by_id = {e.id: e for e in ds.episodes}
    for line in lines:
        assert list(line) == list(RESULT_KEYS), sorted(set(line) ^ set(RESULT_KEYS))
        record = kit.record_of(store, line["episode"])
        episode = by_id[line["episode"]]
        assert line["scene"] == record["scene"] == episode.scene
        assert line["instruction_words"] == record["instruction_words"]
        assert line["instruction_words"] == len(episode.instruction.split()) > 0
        assert line["subtask_quantity"] == record["subtask_quantity"] == episode.subtask_quantity
        for key in SCORE_KEYS:
            assert line[key] == record["score"][key], key
        usage = record["usage"]
        assert line["model_calls"] == usage["model_calls"] == len(record["steps"]) > 0
        assert line["input_tokens"] == usage["input_tokens"] > 0
        assert line["output_tokens"] == usage["output_tokens"] > 0
        assert line["cost_usd"] == usage["cost_usd"]
        assert line["error"] is None and record["error"] is None
