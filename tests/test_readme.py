"""The README is a user guide: the two commands first, at most 300 lines, its results table
the one the code writes from the jobs' summaries, and every relative link resolves."""

import json
import re
from pathlib import Path

from gail_trainer.report.readme_table import BEGIN, END, block, replace_block, results_table

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
#: the summaries the README's block is written from, in its order
TASK_SUMMARIES = ["diff_drive_summary.json", "half_cheetah_velocity-benchmark_summary.json"]


def test_the_two_commands_first_and_at_most_300_lines():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 300
    assert lines[3].startswith("./run.sh ") and lines[4].startswith("./run.sh test ")


def test_the_results_block_is_written_from_the_summaries():
    readme = (ROOT / "README.md").read_text()
    main = json.loads((RESULTS / "quick_summary.json").read_text())
    tasks = [
        json.loads((RESULTS / n).read_text()) for n in TASK_SUMMARIES if (RESULTS / n).exists()
    ]
    assert replace_block(readme, block(main, tasks)) == readme
    # the table is the summary's: a changed figure changes it
    main["policies"]["A-CRL expert"]["regions"]["red"]["worst"] = 0.1234
    assert "0.1234" in results_table(main) and replace_block(readme, block(main, tasks)) != readme
    assert readme.index(BEGIN) < readme.index(END)


def test_every_relative_link_of_the_readme_and_docs_resolves():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    broken = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+://", target) or target.startswith("#"):
                continue
            path = (page.parent / target.split("#", 1)[0]).resolve()
            if not path.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target}")
    assert not broken, broken
