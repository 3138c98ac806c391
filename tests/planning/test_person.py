"""People who answer the loop's questions: category names, and a real person on a (pseudo-)terminal."""

import io
import json
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dashkb.planning.person import TerminalPerson, answer_choices, answer_key
from dashkb.planning.protocols import Person, Question

ROOT = Path(__file__).resolve().parents[2]


def test_answer_keys_are_the_planners_category_names():
    choices = answer_choices()
    assert {"small_office", "large_office", "corridor", "doorway", "meeting_room", "kitchen"} <= set(choices)
    assert "unknown" not in choices
    assert answer_key("small_office") == answer_key("1PO") == answer_key(" One-Person  Office ") == "small_office"
    assert answer_key("MR") == "meeting_room" and answer_key("kitchenette") is None and answer_key("") is None


def test_terminal_person_re_prompts_an_unknown_category_and_takes_dont_know():
    q = Question(4, (1.0, 2.0), (("corridor", 0.7), ("doorway", 0.2)), answer_choices(), "meeting_room", "/x/ask-000.png")
    out = io.StringIO()
    person = TerminalPerson("tester", stdin=io.StringIO("kitchenette\nDon't know\n"), stdout=out)
    assert isinstance(person, Person) and person.ask(q) is None
    text = out.getvalue()
    assert "place n4" in text and "corridor 0.70" in text and "/x/ask-000.png" in text and "meeting_room" in text
    assert "unknown category 'kitchenette'" in text and text.count("What is this place?") == 2
    assert TerminalPerson("t", stdin=io.StringIO("Meeting room\n"), stdout=io.StringIO()).ask(q) == "meeting_room"
    assert TerminalPerson("t", stdin=io.StringIO(""), stdout=io.StringIO()).ask(q) is None    # end of input


_CHILD = """
import sys
sys.path.insert(0, {root!r})
import dashkb.jobs as jobs
from tests.planning.stand_in import GeometryModel
jobs.load_model = lambda *a, **k: (GeometryModel(), {{"source": "test stand-in"}})
from dashkb.cli import main
sys.exit(main(["explore", "--world", "tiny:office_corridor", "--goal", "find-room:meeting_room", "--start", "2.5",
               "1.0", "--out", {out!r}, "--json", {js!r}, "--max-steps", "2", "--particles", "5", "--ask", "terminal"]))
"""


def test_cli_ask_terminal_in_a_pseudo_terminal(tmp_path):
    """``dashkb explore --ask terminal`` on a pseudo-terminal: the robot asks (a goal category the
    model does not know may be asked anywhere); the person first names no category
    ("kitchenette": asked again), then does not know, then says corridor. The answers are in the
    summary and in the knowledge base with who gave them."""
    if not hasattr(os, "openpty"):
        pytest.skip("no pseudo-terminals here")
    out, js = tmp_path / "run", tmp_path / "run.json"
    master, slave = os.openpty()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", _CHILD.format(root=str(ROOT), out=str(out), js=str(js))],
                            stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True)
    os.close(slave)
    answers = ["kitchenette", "don't know"]
    text, seen = "", 0
    deadline = time.monotonic() + 900
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 1.0)
            if ready:
                try:
                    chunk = os.read(master, 65536).decode(errors="replace")
                except OSError:          # the child closed the terminal
                    break
                if not chunk:
                    break
                text += chunk
                while text.count("What is this place?") > seen:
                    seen += 1
                    os.write(master, ((answers.pop(0) if answers else "corridor") + "\n").encode())
            elif proc.poll() is not None:
                break
        assert proc.wait(timeout=60) == 0, text[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    assert "unknown category 'kitchenette'" in text and seen >= 2, text[-3000:]
    assert "it takes it for:" in text and "figure:" in text
    d = json.loads(js.read_text())
    asked = d["asked"]
    assert asked and asked[0]["answer"] is None and asked[0]["who"].startswith("terminal:")
    assert d["ask"] == "terminal" and "did not know" in text
    fig = text.split("figure: ", 1)[1].split()[0]
    assert Path(fig).is_file() and Path(fig).parent == out / "questions"
    from dashkb.abox.kb import KnowledgeBase

    stored = KnowledgeBase.load(out / "kb", verify_rdf=False).metadata["answers"]
    assert stored[0]["answer"] is None and stored[0]["who"] == asked[0]["who"]
    assert len(stored) == len(asked) and all(a["who"].startswith("terminal:") for a in stored)
