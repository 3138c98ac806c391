import numpy as np
import pytest
from PIL import Image

from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, load_map_yaml, occupancy_map_from_image, save_map_yaml


def _write(tmp_path, pixels, yaml_text, image_name="m.pgm", fmt="PPM"):
    Image.fromarray(np.asarray(pixels, dtype=np.uint8)).save(tmp_path / image_name, format=fmt)
    (tmp_path / "m.yaml").write_text(yaml_text)
    return tmp_path / "m.yaml"


def test_cell_centre_rule_round_trip():
    m = OccupancyMap(np.zeros((10, 20), np.uint8), 0.05, (-1.0, 2.0))
    rows, cols = np.meshgrid(np.arange(10), np.arange(20), indexing="ij")
    xy = m.world_from_cell(rows.ravel(), cols.ravel())
    r2, c2 = m.cell_from_world(xy)
    assert (r2 == rows.ravel()).all() and (c2 == cols.ravel()).all()
    # the lower-left corner belongs to cell (0, 0); a point 1.5 cells further in to (1, 1)
    r, c = m.cell_from_world(np.array([[-1.0, 2.0], [-0.925, 2.075]]))
    assert r.tolist() == [0, 1] and c.tolist() == [0, 1]
    assert m.extent == pytest.approx((-1.0, 0.0, 2.0, 2.5))


def test_image_rows_are_flipped_and_thresholds_apply():
    # image row 0 is the top (largest y): it must become the last map row
    img = np.array([[0, 254], [205, 128]], dtype=np.uint8)
    m = occupancy_map_from_image(img, 1.0)
    # p = (255 - v) / 255: 0 -> 1.0 occupied, 254 -> 0.004 free, 205 -> 0.196 unknown (not < 0.196), 128 -> 0.498 unknown
    assert m.cells.tolist() == [[UNKNOWN, UNKNOWN], [OCCUPIED, FREE]]
    neg = occupancy_map_from_image(img, 1.0, negate=True)
    # negate: p = v / 255: 205 -> 0.80 occupied, 128 -> 0.50 unknown, 0 -> free, 254 -> occupied
    assert neg.cells.tolist() == [[OCCUPIED, UNKNOWN], [FREE, OCCUPIED]]


def test_load_pgm_yaml_and_save_round_trip(tmp_path):
    pixels = np.full((4, 6), 254, np.uint8)
    pixels[0, :] = 0
    pixels[3, 5] = 205
    y = _write(tmp_path, pixels, "image: m.pgm\nresolution: 0.05\norigin: [-1.0, 2.0, 0.0]\nnegate: 0\n"
                                 "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    m = load_map_yaml(y)
    assert m.shape == (4, 6) and m.resolution == 0.05 and m.origin == (-1.0, 2.0)
    assert (m.cells[3] == OCCUPIED).all()  # image top row = highest y
    assert m.cells[0, 5] == UNKNOWN
    out = save_map_yaml(m, tmp_path / "out" / "saved.yaml")
    again = load_map_yaml(out)
    assert (again.cells == m.cells).all() and again.origin == m.origin and again.resolution == m.resolution


def test_sibling_image_fallback_warns(tmp_path):
    pixels = np.full((3, 3), 254, np.uint8)
    y = _write(tmp_path, pixels, "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", image_name="m.png", fmt="PNG")
    with pytest.warns(UserWarning, match="using m.png beside it"):
        m = load_map_yaml(y)
    assert (m.cells == FREE).all()


@pytest.mark.parametrize(
    "text, message",
    [
        ("resolution: 0.1\norigin: [0, 0, 0]\n", "missing field 'image'"),
        ("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n",
         "field 'resolution' must be between 0.001 and 100.0 m/cell, got -1.0"),
        ("image: m.pgm\nresolution: 1e-300\norigin: [0, 0, 0]\n",
         "field 'resolution' must be between 0.001 and 100.0 m/cell, got 1e-300"),
        ("image: m.pgm\nresolution: .nan\norigin: [0, 0, 0]\n", "field 'resolution' must be a finite number, got nan"),
        ("image: m.pgm\nresolution: 0.1\norigin: [.nan, 0, 0]\n",
         r"field 'origin' must hold finite numbers, got \[nan, 0, 0\]"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 'yes'\n", "field 'negate' must be 0 or 1, got 'yes'"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\noccupied_thresh: 'high'\n",
         "field 'occupied_thresh' must be a finite number, got 'high'"),
        ("image: [m.pgm]\nresolution: 0.1\norigin: [0, 0, 0]\n", r"field 'image' must be a file name, got \['m.pgm'\]"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0]\nmode: scale\n", "only 'trinary'"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n", "rotated map"),
        ("image: gone.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n", "'gone.pgm' does not exist"),
        ("image: [unclosed\n", "not valid YAML"),
    ],
)
def test_bad_yaml_is_refused_with_the_field(tmp_path, text, message):
    y = _write(tmp_path, np.full((2, 2), 254, np.uint8), text)
    with pytest.raises(FileFormatError, match=message) as info:
        load_map_yaml(y)
    assert str(y) in str(info.value)


def test_oversized_image_header_is_refused(tmp_path):
    # a PNG whose header claims 15000 x 15000 pixels (PIL's decompression-bomb limit is 179 M)
    import struct
    import zlib

    Image.new("L", (16, 16), 254).save(tmp_path / "m.png")
    data = bytearray((tmp_path / "m.png").read_bytes())
    data[16:24] = struct.pack(">II", 15000, 15000)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))
    (tmp_path / "m.png").write_bytes(bytes(data))
    (tmp_path / "m.yaml").write_text("image: m.png\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(FileFormatError, match=r"m.png: map image too large: Image size \(225000000 pixels\)"):
        load_map_yaml(tmp_path / "m.yaml")


def test_damaged_image_is_refused(tmp_path):
    (tmp_path / "m.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    (tmp_path / "m.yaml").write_text("image: m.png\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(FileFormatError, match="m.png: cannot read map image"):
        load_map_yaml(tmp_path / "m.yaml")


def test_crop_pads_with_unknown_and_keeps_alignment():
    cells = np.zeros((10, 10), np.uint8)
    cells[5, 5] = OCCUPIED
    m = OccupancyMap(cells, 0.1, (0.0, 0.0))
    c = m.crop(0.3, 0.3, 1.3, 1.3)
    assert c.shape == (10, 10) and c.origin == pytest.approx((0.3, 0.3))
    assert c.cells[2, 2] == OCCUPIED  # world cell (5, 5)
    assert (c.cells[7:, :] == UNKNOWN).all() and (c.cells[:, 7:] == UNKNOWN).all()
    assert m.state_at(np.array([[0.55, 0.55], [-1.0, 0.0]])).tolist() == [OCCUPIED, UNKNOWN]


def test_map_validation():
    with pytest.raises(InvalidInputError, match="must be 2-D"):
        OccupancyMap(np.zeros(3, np.uint8), 0.1)
    with pytest.raises(InvalidInputError, match="only FREE"):
        OccupancyMap(np.full((2, 2), 7), 0.1)


def test_cold_floor_map_loads_with_fallback(cold_root):
    y = cold_root / "groundtruth" / "Stockholm" / "floor4" / "map.yaml"
    with pytest.warns(UserWarning, match="map.png"):
        m = load_map_yaml(y)
    # SOURCE.md: floor4 is 3360x4160 px (W x H) with origin (-33.0, -39.4), 0.02 m/px
    assert m.shape == (4160, 3360)
    assert m.origin == pytest.approx((-33.0, -39.4)) and m.resolution == pytest.approx(0.02)
    counts = m.counts()
    assert counts["free"] > 0 and counts["occupied"] > 0 and counts["unknown"] > 0
