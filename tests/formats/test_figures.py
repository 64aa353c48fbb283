"""The one PNG writer of the pipeline's plots."""

from __future__ import annotations

from facadebench.formats.figures import DPI, pyplot, write_figure


def test_a_figure_is_written_as_a_png_of_its_size_and_closed(tmp_path):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(2.0, 1.0))
    ax.plot([0, 1], [0, 1])
    path = write_figure(fig, tmp_path / "sub" / "f.png", tight=False)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    # IHDR: width and height in pixels, big-endian, at bytes 16-24: 2 x 1 in at DPI
    assert (int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")) == (2 * DPI, DPI)
    assert not plt.fignum_exists(fig.number)  # closed: a study's hundreds of plots do not pile up
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["f.png"]  # no temporary left
