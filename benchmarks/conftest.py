"""Collects every benchmark's figure and prints them as one table at the end of `make bench`.

Figures are steps per second measured in the same pytest run (best round), so ratios
between them are meaningful on a noisy shared machine; absolute values vary +-30%.
"""

RESULTS: dict[str, float] = {}  # name -> steps/s
NOTES: list[str] = []
FINAL: list[str] = []  # the closing lines, in this order: update, training step, projection


def pytest_terminal_summary(terminalreporter):
    if not RESULTS:
        return
    tr = terminalreporter
    tr.write_sep("=", "repro benchmark summary (steps per second, best round)")
    width = max(len(k) for k in RESULTS)
    for key, value in RESULTS.items():
        tr.write_line(f"{key:<{width}}  {value:>10,.0f}")
    for note in NOTES:
        tr.write_line(note)
    gru_update = [n for n in NOTES if n.startswith("gru update speedup")]
    for line in gru_update + FINAL:
        tr.write_line(line)
