"""The hand-written palette PNGs decode, with a stock decoder, to exactly their colours."""

import io

import numpy as np
import pytest
from PIL import Image

from recorders.renderings import palette_png


@pytest.mark.parametrize(("colours", "width"), [(9, 641), (9, 640), (130, 37), (256, 1)])
def test_palette_png_round_trips_through_pil(colours: int, width: int) -> None:
    rng = np.random.default_rng(colours + width)
    palette = rng.integers(0, 256, (colours, 3), dtype=np.uint8)
    index = rng.integers(0, colours, (23, width), dtype=np.uint8)
    index[0, 0] = colours - 1  # the largest index, in the first and the last pixel
    index[-1, -1] = colours - 1
    data = palette_png(index, tuple(palette.ravel().tolist()), transparent=0)
    im = Image.open(io.BytesIO(data))
    im.load()  # verifies the chunk CRCs and the zlib stream
    assert im.size == (width, 23)
    rgba = np.asarray(im.convert("RGBA"))
    np.testing.assert_array_equal(rgba[..., :3], palette[index])
    np.testing.assert_array_equal(rgba[..., 3], np.where(index == 0, 0, 255))
    opaque = np.asarray(
        Image.open(io.BytesIO(palette_png(index, tuple(palette.ravel())))).convert("RGBA")
    )
    assert (opaque[..., 3] == 255).all()


def test_every_reason_the_selection_gives_has_a_colour_a_label_and_a_draw_rank() -> None:
    from jenga_stream.selection import select as sel
    from recorders.renderings import DRAW_ORDER
    from recorders.style import FATE_COLOURS, FATE_LABELS

    reasons = {*sel.REASONS.values(), sel.PICKED, sel.NOT_TOP_K, *sel.NOT_A_HYPOTHESIS}
    reasons |= {sel.ISOLATED, sel.DUPLICATE}
    for reason in reasons:
        assert reason in FATE_COLOURS and reason in FATE_LABELS and reason in DRAW_ORDER, reason
