"""relformer-bag from-posed: a user's own posed photographs (poses.csv, intrinsics.csv) as a bag."""

from __future__ import annotations

import numpy as np
import pytest

from relformer_ros.bags.trajectory import iter_messages, read_segments, read_trajectory
from relformer_ros.data import image_io
from relformer_ros.tools import bag as bag_cli

W, H = 12, 8
FX, FY, CX, CY = 10.0, 11.0, 5.5, 3.5  # OpenCV's principal point (pixel centres)


def _posed_set(root, n=5, fx=FX):
    """n images in name order, camera i at x = i, with one camera (the last ``fx`` differs
    if given)."""
    (root / "images").mkdir(parents=True)
    poses, cams = ["image,tx,ty,tz,qw,qx,qy,qz"], ["image,fx,fy,cx,cy,width,height"]
    rng = np.random.default_rng(0)
    for i in range(n):
        name = f"images/{i:02d}.png"
        image_io.write_rgb(root / name, rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        poses.append(f"{name},{i}.0,0.5,1.5,1,0,0,0")
        cams.append(f"{name},{fx if i == n - 1 else FX},{FY},{CX},{CY},{W},{H}")
    (root / "poses.csv").write_text("\n".join(poses) + "\n")
    (root / "intrinsics.csv").write_text("\n".join(cams) + "\n")
    return root


def test_every_other_image_maps_and_the_rest_are_queries(tmp_path, capsys):
    src, out = _posed_set(tmp_path / "hall"), tmp_path / "hall_bag"
    assert bag_cli.main(["from-posed", str(src), str(out), "--rate-hz", "1"]) == 0
    mapping, query = read_segments(out)
    assert (mapping.role, mapping.count, query.role, query.count) == ("mapping", 3, "query", 2)
    truth = read_trajectory(out, "/ground_truth/pose")
    assert truth.positions[:, 0].tolist() == [0.0, 2.0, 4.0, 1.0, 3.0]
    assert np.allclose(truth.positions[:, 1:], [0.5, 1.5])
    assert np.diff(truth.stamps_ns)[0] == 1_000_000_000
    info = next(m for _, _, _, m in iter_messages(out, ("/camera/camera_info",)))
    assert (info.width, info.height) == (W, H)
    assert np.allclose([info.k[0], info.k[4], info.k[2], info.k[5]], [FX, FY, CX, CY])  # as given
    assert "hall-query" in capsys.readouterr().out


def test_a_set_of_two_cameras_is_refused_naming_the_image(tmp_path, capsys):
    src = _posed_set(tmp_path / "mixed", fx=20.0)
    assert bag_cli.main(["from-posed", str(src), str(tmp_path / "b")]) == 1
    err = capsys.readouterr().err
    assert "04.png has another camera" in err and "a bag carries one camera" in err
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("every, counts", [(1, [5]), (3, [2, 3])])
def test_mapping_every_picks_the_mapping_images(tmp_path, every, counts):
    src, out = _posed_set(tmp_path / "s"), tmp_path / "o"
    assert bag_cli.main(["from-posed", str(src), str(out), "--mapping-every", str(every)]) == 0
    assert [s.count for s in read_segments(out)] == counts
