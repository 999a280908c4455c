"""Atomic output files: a figure or text either appears whole or not at all."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from experiments.outputs import save_figure, write_text  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_a_saved_figure_is_a_whole_png_and_leaves_no_temporary_file(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    path = save_figure(fig, tmp_path / "plot.png", dpi=50)
    plt.close(fig)
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and data.endswith(b"IEND\xaeB`\x82")  # PNG's closing chunk
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


def test_a_failing_figure_save_keeps_the_previous_file(tmp_path):
    path = write_text(tmp_path / "plot.png", "the previous run's figure")
    fig, _ = plt.subplots()

    class Boom(Exception):
        pass

    def failing_savefig(target, **kwargs):
        open(target, "wb").write(b"half a png")
        raise Boom

    fig.savefig = failing_savefig
    with pytest.raises(Boom):
        save_figure(fig, path)
    plt.close(fig)
    assert path.read_text() == "the previous run's figure"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]
