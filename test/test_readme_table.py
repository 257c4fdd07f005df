"""The README's benchmark table is bench/results.json, not a copy typed by hand."""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'bench'))

import readme_table  # noqa: E402


def test_readme_table_is_generated_from_results():
    figures = json.loads((ROOT / 'bench' / 'results.json').read_text())['figures']
    text = (ROOT / 'README.md').read_text()
    a, b = readme_table.block(text)
    assert text[a:b].rstrip('\n') == readme_table.render(figures), \
        'README.md benchmark table differs from bench/results.json: run ' \
        '`.venv/bin/python bench/readme_table.py`'


def test_every_row_names_a_measured_figure():
    figures = json.loads((ROOT / 'bench' / 'results.json').read_text())['figures']
    named = {n for row in readme_table.ROWS for n in row[:2] if n}
    assert sorted(named - set(figures)) == []


def test_render_marks_a_missing_figure(tmp_path):
    readme = tmp_path / 'README.md'
    readme.write_text(f'head\n{readme_table.BEGIN}\nold\n{readme_table.END}\ntail\n')
    results = tmp_path / 'results.json'
    results.write_text(json.dumps({'figures': {'plant_step_us_batch1': {
        'value': 29.3649, 'unit': 'us', 'note': ''}}}))
    assert readme_table.update(readme, results)
    text = readme.read_text()
    assert ('| `plant_step_us_batch1` | 29.36 us | not measured '
            '(`plant_step_us_batch1_float_path`)') in text
    assert text.startswith('head\n') and text.endswith(f'{readme_table.END}\ntail\n')
    assert not readme_table.update(readme, results)
