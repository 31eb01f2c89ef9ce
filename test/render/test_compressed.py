"""render.compressed: the CompressedImage payloads of /render/image/compressed (image_transport's
format strings; PNG lossless, JPEG close and deterministic) and the reading side."""
import numpy as np
import pytest

from destruction_sim.render.compressed import decode, encode, image_of


def frame(seed=0, h=90, w=160):
    """A rendered-looking frame: gradients, a few flat boxes and the shading's low noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([x * 255 // w, y * 255 // h, (x + y) * 255 // (w + h)], axis=2).astype(np.uint8)
    for _ in range(5):
        x0, y0 = rng.integers(0, w - 20), rng.integers(0, h - 20)
        img[y0:y0 + 20, x0:x0 + 20] = rng.integers(0, 256, 3)
    return np.clip(img + rng.integers(-3, 4, img.shape), 0, 255).astype(np.uint8)


def test_png_is_lossless_and_named_as_image_transport_names_it():
    img = frame()
    fmt, data = encode(img, "png")
    assert fmt == "rgb8; png compressed bgr8"
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert np.array_equal(decode(fmt, data), img)


def test_jpeg_is_close_smaller_and_the_same_bytes_every_time():
    img = frame(1, 180, 320)
    fmt, data = encode(img, "jpeg", 90)
    assert fmt == "rgb8; jpeg compressed bgr8" and data[:2] == b"\xff\xd8"
    back = decode(fmt, data)
    assert back.shape == img.shape
    err = np.abs(back.astype(int) - img)
    assert err.mean() < 3.0
    assert len(data) < len(encode(img, "png")[1])
    assert encode(img, "jpeg", 90)[1] == data                # a re-render can be compared byte for byte
    assert len(encode(img, "jpeg", 30)[1]) < len(data)        # quality is honoured


def test_bad_settings_and_payloads_say_what_is_wrong():
    img = frame()
    with pytest.raises(ValueError, match="must be one of"):
        encode(img, "webp")
    with pytest.raises(ValueError, match="1..95"):
        encode(img, "jpeg", 0)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        encode(img[..., 0], "png")
    with pytest.raises(ValueError, match="does not decode"):
        decode("rgb8; png compressed bgr8", b"not a png")
    with pytest.raises(ValueError, match="neither png nor jpeg"):
        decode("rgb8; theora", b"")


def test_image_of_reads_both_message_types():
    from sensor_msgs.msg import CompressedImage, Image
    img = frame(2)
    fmt, data = encode(img, "png")
    c = CompressedImage(format=fmt, data=data)
    assert np.array_equal(image_of(c), img)
    raw = Image(height=img.shape[0], width=img.shape[1], encoding="rgb8", step=3 * img.shape[1], data=img.tobytes())
    assert np.array_equal(image_of(raw), img)
    with pytest.raises(ValueError, match="rgb8"):
        image_of(Image(height=1, width=1, encoding="mono8", step=1, data=b"\x00"))
