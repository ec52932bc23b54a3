"""What the 3D view does with each figure: feet never below the floor, contact markers under the
feet in stance, the follow camera (real viser, a WebSocket client that speaks viser's protocol)."""

from __future__ import annotations

import threading
import time

import msgspec
import numpy as np
import pytest

from backend.testing.viewer_helpers import decode_viser_frame
from backend.viewer import SkeletonViewer, ViewerParams
from backend.viewer.camera_follow import framing_distance
from backend.viewer.figure_state import CONTACT_RADIUS_M, FigureBody
from fusion.math import quaternion as qt
from fusion.skeleton.body_model import build_body
from fusion.skeleton.coupled_joints import coupled_skeleton


@pytest.fixture(scope="module")
def sk():
    return coupled_skeleton(build_body(1.75, hands=False))


@pytest.fixture(scope="module")
def viewer(sk):
    v = SkeletonViewer(sk, ViewerParams(max_rate_hz=240.0)).start()
    yield v
    v.stop()


def _show(viewer, *args, **kw):
    n = viewer.stats().drawn
    assert viewer.publish(*args, **kw)
    assert viewer.wait_drawn(n + 1)


def _npose(sk):
    return np.tile(qt.IDENTITY, (len(sk.segments), 1))


def _lowest_sole(viewer, figure=0):
    q, joints, skeleton = viewer.drawn(figure)
    return float(FigureBody.of(skeleton).sole_points(q, joints)[:, 2].min())


def test_a_figure_sunk_into_the_floor_is_drawn_standing_on_it_and_a_jump_stays_a_jump(viewer, sk):
    body = FigureBody.of(sk)
    q = _npose(sk)
    standing = body.rest_pose(0.0)[1][0]  # the root's height when the soles touch the floor
    _show(viewer, q, p_world_root=standing - [0.0, 0.0, 0.12])
    assert _lowest_sole(viewer) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(viewer.drawn()[1][0], standing, atol=1e-9)
    _show(viewer, q, p_world_root=standing + [0.0, 0.0, 0.3])
    assert _lowest_sole(viewer) == pytest.approx(0.3, abs=1e-9)


def test_a_foot_in_stance_gets_a_contact_marker_on_the_floor_under_it(viewer, sk):
    body = FigureBody.of(sk)
    q = _npose(sk)
    root = body.rest_pose(0.0)[1][0] + [0.5, -0.2, 0.0]
    _show(viewer, q, p_world_root=root, stance=("l",))
    h = viewer.handles()["/body/contacts"]
    scale, pos = np.asarray(h.batched_scales), np.asarray(h.batched_positions)
    assert scale[0, 0] == pytest.approx(CONTACT_RADIUS_M) and scale[1].max() < 1e-3
    soles = body.sole_points(q, viewer.drawn()[1])
    left = [i for i, s in enumerate(body.sole_side) if s == "l"]
    np.testing.assert_allclose(pos[0, :2], soles[left, :2].mean(axis=0), atol=1e-5)
    assert 0.0 < pos[0, 2] < 0.01  # on the floor
    _show(viewer, q, p_world_root=root, stance=("l", "r"))
    assert np.asarray(viewer.handles()["/body/contacts"].batched_scales)[:, 0].min() == pytest.approx(
        CONTACT_RADIUS_M
    )
    _show(viewer, q, p_world_root=root + [0.0, 0.0, 0.2], stance=())  # in flight: no markers
    assert np.asarray(viewer.handles()["/body/contacts"].batched_scales).max() < 1e-3


def test_a_figure_can_have_its_own_proportions(viewer, sk):
    small = coupled_skeleton(build_body(1.5, lengths={"upper_arm": 0.33}, hands=False))
    viewer.set_figure_skeleton(0, small)
    try:
        _show(viewer, _npose(sk), p_world_root=[0.0, 0.0, 1.5])
        assert viewer.drawn()[2] is small
        L = viewer.layout
        row = [
            i
            for i, s in enumerate(L.bone_segment)
            if sk.segments[s] == "upper_arm_l" and not L.bone_is_connector[i]
        ]
        assert np.asarray(viewer.handles()["/body/bones"].batched_scales)[row[0], 2] == pytest.approx(0.33)
        with pytest.raises(ValueError, match="segments"):
            viewer.set_figure_skeleton(0, build_body(1.5))
    finally:
        viewer.set_figure_skeleton(0, None)
        _show(viewer, _npose(sk), p_world_root=[0.0, 0.0, 1.5])
    assert viewer.drawn()[2] is sk


# ---- the follow camera ------------------------------------------------------------------------


class _Browser:
    """A viser client over a real WebSocket: reports a camera as the browser does, collects the
    camera moves the server sends."""

    def __init__(self, port, position, look_at, width=390, height=844, fov=0.9):
        import viser
        from websockets.sync.client import connect

        self.fov, self.aspect = fov, width / height
        self.ws = connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        )
        self.messages: list[dict] = []
        self.frames: list[list[dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        cam = {"type": "ViewerCameraMessage", "wxyz": (1.0, 0.0, 0.0, 0.0), "position": tuple(map(float, position)),
               "fov": fov, "near": 0.01, "far": 100.0, "image_height": height, "image_width": width,
               "look_at": tuple(map(float, look_at)), "up_direction": (0.0, 0.0, 1.0)}  # fmt: skip
        self.ws.send(msgspec.msgpack.encode(cam))

    def _read(self):
        while not self._stop.is_set():
            try:
                data = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed
                return
            frame = decode_viser_frame(data)[0]
            self.messages += frame
            self.frames.append(frame)

    def moves(self, kind):
        """Where each message window left the camera's ``kind`` ("look_at", "position")."""
        name = {"look_at": "SetCameraLookAtMessage", "position": "SetCameraPositionMessage"}[kind]
        out = []
        for frame in list(self.frames):
            got = [m[kind] for m in frame if m["type"] == name]
            if got:
                out.append(np.array(got[-1]))
        return out

    def close(self):
        self._stop.set()
        self.ws.close()
        self._thread.join(2)


def _wait(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_the_follow_camera_glides_after_a_walking_figure_frames_it_on_a_phone_and_can_be_switched_off(sk):
    v = SkeletonViewer(sk, ViewerParams(max_rate_hz=240.0)).start()
    body_cam = v.camera("body")
    hand_cam = v.camera("hand")
    phone = _Browser(v.port, body_cam.position, body_cam.look_at)  # 390 x 844, upright
    hands = _Browser(v.port, hand_cam.position, hand_cam.look_at)
    try:
        assert _wait(lambda: any("Follow camera" in str(m.get("props", "")) for m in phone.messages))
        toggle = next(m for m in phone.messages if "Follow camera" in str(m.get("props", "")))
        assert toggle["value"] is True and v.follow
        assert _wait(lambda: len(v.server.get_clients()) == 2)
        time.sleep(0.3)  # both cameras reported
        q = _npose(sk)
        standing = FigureBody.of(sk).rest_pose(0.0)[1][0]
        lag = []
        for x in np.linspace(0.0, 3.0, 61):  # a 3 m walk along x in 5 cm steps
            _show(v, q, p_world_root=standing + [x, 0.0, 0.0])
            lag.append(x - v.follow_target()[0])
            time.sleep(1 / 120)
        assert max(lag) > 0.02  # smoothed: the target trails the walking figure...
        pts = v.placed(*v.drawn()[:2]).ball_pos
        middle = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        end = time.monotonic() + 10
        while np.linalg.norm(v.follow_target() - middle) > 0.005 and time.monotonic() < end:
            _show(v, q, p_world_root=standing + [3.0, 0.0, 0.0])  # ... and catches up once it stands
            time.sleep(1 / 60)
        assert np.linalg.norm(v.follow_target() - middle) <= 0.005
        assert _wait(lambda: np.linalg.norm(phone.moves("look_at")[-1] - v.follow_target()) < 1e-3)
        look = np.array(phone.moves("look_at"))
        pos = np.array(phone.moves("position"))
        print(f"{len(look)} camera moves; look_at x from {look[0, 0]:.3f} to {look[-1, 0]:.3f} m")
        assert len(look) > 20 and np.all(np.diff(look[:, 0]) > -1e-6)  # it never swings back
        # framed: every drawn point of the figure inside the narrower (horizontal) field of view
        pts = v.placed(*v.drawn()[:2]).ball_pos
        eye, at = pos[-1], look[-1]
        fwd = (at - eye) / np.linalg.norm(at - eye)
        half_h = np.arctan(np.tan(phone.fov / 2) * phone.aspect)
        ang = np.arccos(np.clip((pts - eye) @ fwd / np.linalg.norm(pts - eye, axis=1), -1, 1))
        assert ang.max() < half_h, (np.degrees(ang.max()), np.degrees(half_h))
        assert np.linalg.norm(eye - at) >= framing_distance(1.0, phone.fov, phone.aspect) * 0.99
        assert not hands.moves("look_at")  # the hand view's camera stays at the hand stage
        # switched off in the view's panel: the camera stays where it is
        phone.ws.send(
            msgspec.msgpack.encode(
                {"type": "GuiUpdateMessage", "uuid": toggle["uuid"], "updates": {"value": False}}
            )
        )
        assert _wait(lambda: not v.follow)
        n = len(phone.moves("look_at"))
        for x in np.linspace(3.0, 1.0, 20):
            _show(v, q, p_world_root=standing + [x, 0.0, 0.0])
        time.sleep(0.3)
        assert len(phone.moves("look_at")) == n
        assert v.follow_target()[0] < 2.9  # the target still moves: switching on again follows at once
    finally:
        phone.close()
        hands.close()
        v.stop()


def test_the_follow_target_is_low_pass_filtered_and_the_framing_fits_the_narrower_view():
    from backend.viewer.camera_follow import CameraFollow, FollowParams

    f = CameraFollow(None, FollowParams(smoothing_s=0.4, margin=1.0, min_radius_m=0.1), (0.0, 0.0, -40.0))
    body = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.8]])
    f.update([body], 0.0)
    np.testing.assert_allclose(f.target, [0.0, 0.0, 0.9])
    assert f.radius_m == pytest.approx(0.9)
    f.update([body + [1.0, 0.0, 0.0]], 1 / 30)  # the figure jumps 1 m: the target moves 8 % of it
    assert f.target[0] == pytest.approx(1 - np.exp(-1 / 12))
    f.update([body + [1.0, 0.0, 0.0]], 10.0)  # and is there after a while
    assert f.target[0] == pytest.approx(1.0)
    # an upright phone (aspect 0.46) backs off further than a landscape screen for the same figure
    assert framing_distance(1.0, 0.9, 390 / 844) > 1.8 * framing_distance(1.0, 0.9, 16 / 9) > 0
    assert framing_distance(1.0, 0.9, 16 / 9) == pytest.approx(1 / np.sin(0.45))
