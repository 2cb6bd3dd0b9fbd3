import numpy as np
import pytest
from mpeg4face.decoder.errors import InputError
from mpeg4face.decoder.face.fapu import Fapu, fapu_from_feature_points


def test_generic_head_fapus_are_positive_and_human(head, fp):
    f = head.fapu
    ref = f.reference()
    assert all(v > 0 for v in ref.values())
    # the definitions of the standard, on the neutral feature points
    assert f.ES0 == pytest.approx(fp["3.5"][0] - fp["3.6"][0])
    assert f.MW0 == pytest.approx(fp["8.3"][0] - fp["8.4"][0])
    assert f.MNS0 == pytest.approx(fp["9.15"][1] - fp["2.2"][1])
    assert f.ENS0 == pytest.approx(fp["3.5"][1] - fp["9.15"][1])
    assert f.IRISD0 == pytest.approx(fp["3.1"][1] - fp["3.3"][1])
    # human proportions (adult averages: ES 63 mm, MW 50 mm, iris 11.7 mm, ENS 45 mm, MNS 20 mm)
    assert 1.0 < f.ES0 / f.MW0 < 1.4
    assert 0.12 < f.IRISD0 / f.ES0 < 0.22
    assert 0.5 < f.ENS0 / f.ES0 < 0.9
    assert 0.3 < f.MNS0 / f.ENS0 < 0.8
    # a head of human size: eye separation 5.5-7 cm in decimetres
    assert 0.55 < f.ES0 < 0.7


def test_units_are_a_1024th_and_au_is_fixed():
    f = Fapu(IRISD0=1024.0, ES0=2048.0, ENS0=512.0, MNS0=256.0, MW0=3072.0)
    assert (f.IRISD, f.ES, f.ENS, f.MNS, f.MW, f.AU) == (1.0, 2.0, 0.5, 0.25, 3.0, 1e-5)
    assert f.unit("MW") == 3.0 and f.unit("AU") == 1e-5
    with pytest.raises(KeyError):
        f.unit("XX")


def test_fapus_scale_with_the_face_and_ignore_translation(fp):
    base = fapu_from_feature_points(fp)
    moved = fapu_from_feature_points({k: 2.5 * v + (3.0, -1.0, 7.0) for k, v in fp.items()})
    for k, v in base.reference().items():
        assert moved.reference()[k] == pytest.approx(2.5 * v)


def test_missing_pupils_fall_back_to_eye_corners(fp):
    partial = {k: v for k, v in fp.items() if k not in ("3.5", "3.6")}
    f = fapu_from_feature_points(partial)
    mid_l = (fp["3.7"] + fp["3.11"]) / 2
    mid_r = (fp["3.8"] + fp["3.12"]) / 2
    assert f.ES0 == pytest.approx(mid_l[0] - mid_r[0])


def test_degenerate_or_incomplete_faces_are_rejected(fp):
    flat = {k: v * (1.0, 0.0, 1.0) for k, v in fp.items()}
    with pytest.raises(InputError, match="degenerate"):
        fapu_from_feature_points(flat, "face.fdp")
    with pytest.raises(InputError, match="9.15"):
        fapu_from_feature_points({k: v for k, v in fp.items() if k != "9.15"}, "face.fdp")
