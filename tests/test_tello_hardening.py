"""The Tello link under attack (loopback only, bounded): corrupt slices and spoofed streams after the
camera stops must not keep the video "fresh"; the drone hovers within the stale-video limit."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable

import pytest

from flight_helpers import SpyTello, make_pipeline
from flowavoid.avoidance.supervisor import SafetySupervisor
from flowavoid.fly import FlightStep, fly
from flowavoid.vehicles.tello import H264UdpReceiver, TelloStateReceiver
from flowavoid.vehicles.tello_emulator import TelloEmulator

MAX_AGE_S = 0.5
#: Transit and scheduling slack for the spy's view of "sent after the last good frame".
SPY_SLACK_S = 0.15
SPOOF_HOST = "127.0.0.2"  # another address on the loopback interface: not the Tello's


def _corrupt_slices(width: int, height: int, seed: int) -> Callable[[int], list[bytes]]:
    """The camera's own P frames with their second half zeroed: the decoder conceals the damage
    and marks the picture corrupt (an attacker replaying the Tello's stream from its address)."""
    import av

    emu = TelloEmulator(width=width, height=height, seed=seed)  # only its encoder and pictures
    encoder = emu.make_encoder()
    frames = []
    for n in range(2 * emu.gop_frames):
        picture = av.VideoFrame.from_ndarray(emu.frame_image(n), format="bgr24").reformat(format="yuv420p")
        picture.pts = n
        payload = bytearray(b"".join(bytes(p) for p in encoder.encode(picture)))
        if n % emu.gop_frames:  # P frames only: never a clean key frame
            half = len(payload) // 2
            payload[half:] = bytes(len(payload) - half)
            frames.append(bytes(payload))

    def make(n: int) -> list[bytes]:
        payload = frames[n % len(frames)]
        return [payload[i:i + 1460] for i in range(0, len(payload), 1460)]

    return make


def _sender(host: str, dest: tuple[str, int], make: Callable[[int], list[bytes]], stop: threading.Event,
            fps: float = 30.0) -> threading.Thread:
    def run() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind((host, 0))
            n = 0
            while not stop.wait(1.0 / fps):
                for chunk in make(n):
                    sock.sendto(chunk, dest)
                n += 1

    thread = threading.Thread(target=run, name="test-attacker", daemon=True)
    thread.start()
    return thread


def _fly_and_attack(emu: TelloEmulator, attack: Callable[[SpyTello], Callable[[int], list[bytes]]], *,
                    host: str) -> tuple[SpyTello, object, float, list]:
    vehicle = SpyTello(host="127.0.0.1", command_port=emu.command_port, local_host="127.0.0.1", state_port=0,
                       video_port=0, command_timeout_s=0.25, motion_timeout_s=0.5, retries=1, video_timeout_s=4.0,
                       arm=True)
    stop = threading.Event()
    cut: dict[str, float] = {}
    steps: list[FlightStep] = []

    def on_step(step: FlightStep) -> None:
        steps.append(step)
        if "t" not in cut and step.t_s > 1.0:
            emu.stop_video()  # the real camera stops; the attacker goes on
            cut["t"] = time.monotonic()
            _sender(host, ("127.0.0.1", vehicle.video_port), attack(vehicle), stop)

    sup = SafetySupervisor(max_frame_age_s=MAX_AGE_S, land_after_stale_s=1.0)
    try:
        summary = fly(vehicle, make_pipeline(tracking={"name": "none"}), sup, control_rate_hz=60.0,
                      handle_signals=False, max_time_s=8, on_step=on_step)
    finally:
        stop.set()
    moving = [r for r in emu.received if r.text.startswith("rc ") and r.text != "rc 0 0 0 0"]
    assert moving, "the Tello must have been flying before the cut for the test to mean anything"
    # Seen from the drone: no non-zero stick later than the stale limit after the camera stopped
    # (plus the frames still in flight at the cut and transit slack).
    late = [r.text for r in moving if r.received_s > cut["t"] + MAX_AGE_S + 0.25]
    assert not late, f"{len(late)} motion commands after the stale-video limit, e.g. {late[:3]}"
    return vehicle, summary, cut["t"], steps


@pytest.mark.slow
def test_corrupt_slices_from_the_tellos_address_do_not_keep_the_video_fresh():
    with TelloEmulator(seed=0) as emu:
        attack = _corrupt_slices(emu.width, emu.height, seed=0)
        vehicle, summary, cut_s, steps = _fly_and_attack(emu, lambda v: attack, host="127.0.0.1")
    info = steps[-1].step.observation.info
    assert info["corrupt_frames"] + info["decode_errors"] > 0  # the corrupt pictures were seen and counted
    assert summary.motion_commands_on_stale_video == 0
    assert max(vehicle.spy_motion_delays()) <= MAX_AGE_S + SPY_SLACK_S
    assert not [s for s in steps if s.supervised.command.is_motion and s.frame_age_s > MAX_AGE_S]
    assert summary.interventions.get("stale_video", 0) > 0  # it hovered, then landed
    assert summary.end_reason.startswith("vehicle terminated after LAND")


@pytest.mark.slow
def test_a_spoofed_stream_from_another_host_is_dropped_and_trips_the_link_rule():
    emu_for_encoding = TelloEmulator(width=320, height=240, seed=5)  # only its encoder and pictures
    encoder = emu_for_encoding.make_encoder()

    def spoofed_video(vehicle: SpyTello) -> Callable[[int], list[bytes]]:
        import av

        def make(n: int) -> list[bytes]:
            picture = av.VideoFrame.from_ndarray(emu_for_encoding.frame_image(n), format="bgr24").reformat(
                format="yuv420p")
            picture.pts = n
            payload = b"".join(bytes(p) for p in encoder.encode(picture))
            return [payload[i:i + 1460] for i in range(0, len(payload), 1460)]

        return make

    with TelloEmulator(seed=0) as emu:
        vehicle, summary, _, steps = _fly_and_attack(emu, spoofed_video, host=SPOOF_HOST)
    info = steps[-1].step.observation.info
    assert info["foreign_video_datagrams"] > 0
    assert summary.interventions.get("link", 0) > 0  # the flight on spoofed packets tripped the link rule
    assert summary.motion_commands_on_stale_video == 0
    assert max(vehicle.spy_motion_delays()) <= MAX_AGE_S + SPY_SLACK_S
    assert summary.end_reason.startswith("vehicle terminated after LAND")


def test_receivers_drop_datagrams_from_other_hosts():
    rx_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx_sock.bind(("127.0.0.1", 0))
    receiver = TelloStateReceiver(rx_sock, expected_host="127.0.0.1")
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind((SPOOF_HOST, 0))
    genuine = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    genuine.bind(("127.0.0.1", 0))
    try:
        receiver.start()
        for _ in range(5):
            spoof.sendto(b"bat:99;h:500;", rx_sock.getsockname())
        genuine.sendto(b"bat:42;h:80;", rx_sock.getsockname())
        assert receiver.wait(2.0)
        deadline = time.monotonic() + 2.0
        while receiver.foreign_datagrams < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        fields, _ = receiver.latest()
        assert fields == {"bat": 42.0, "h": 80.0}
        assert receiver.foreign_datagrams == 5 and receiver.packets == 1
    finally:
        receiver.close()
        for s in (rx_sock, spoof, genuine):
            s.close()


def test_a_corrupt_picture_is_dropped_until_the_next_key_frame():
    class Picture:
        def __init__(self, corrupt: bool, key: bool) -> None:
            self.is_corrupt, self.key_frame = corrupt, key

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx = H264UdpReceiver(sock)
        verdicts = [rx._clean(Picture(c, k)) for c, k in
                    [(False, True), (False, False), (True, False), (False, False), (False, True), (False, False)]]
    finally:
        sock.close()
    assert verdicts == [True, True, False, False, True, True]
    assert rx.corrupt_frames == 2


def test_sockets_bind_to_the_interface_that_routes_to_the_tello():
    from flowavoid.errors import VehicleError
    from flowavoid.vehicles.tello import TelloVehicle
    from flowavoid.vehicles.tello.link import route_interface

    assert route_interface("127.0.0.1") == "127.0.0.1"
    assert TelloVehicle().settings.local_host == "auto"  # not 0.0.0.0: no other interface hears it
    with pytest.raises(VehicleError, match="no network route"):
        route_interface("255.255.255.255")  # no unicast route (EACCES): the message names the Wi-Fi


def test_an_auto_bound_vehicle_listens_on_the_loopback_only_when_the_tello_is_there():
    with TelloEmulator(seed=0) as emu:
        vehicle = SpyTello(host="127.0.0.1", command_port=emu.command_port, state_port=0, video_port=0,
                           command_timeout_s=0.25, retries=1, video_timeout_s=4.0)
        with vehicle:
            vehicle.reset()
            assert vehicle._link._state_sock.getsockname()[0] == "127.0.0.1"


def test_the_stick_watchdog_hovers_when_the_loop_stalls():
    """The Tello holds its last sticks: a loop that stops calling step() must not fly on at full forward."""
    from flowavoid.types import Command, CommandLabel

    with TelloEmulator(seed=0) as emu:
        vehicle = SpyTello(host="127.0.0.1", command_port=emu.command_port, local_host="127.0.0.1", state_port=0,
                           video_port=0, command_timeout_s=0.25, motion_timeout_s=0.5, retries=1, video_timeout_s=4.0,
                           arm=True, stick_timeout_s=0.2)
        with vehicle:
            vehicle.reset()
            vehicle.step(Command(forward_mps=1.0, label=CommandLabel.FORWARD))
            sent_at = time.monotonic()
            time.sleep(0.6)  # the loop stalls
            rcs = [r for r in emu.received if r.text.startswith("rc ")]
            assert rcs[-1].text == "rc 0 0 0 0", [r.text for r in rcs[-3:]]
            forward = [r for r in rcs if r.text == "rc 0 100 0 0"]
            hover = next(r for r in rcs if r.received_s > forward[-1].received_s)
            assert hover.text == "rc 0 0 0 0" and hover.received_s - sent_at < 0.2 + 0.15
            assert vehicle.step(Command.hover()).observation.info["watchdog_hovers"] == 1
            vehicle.step(Command(forward_mps=1.0, label=CommandLabel.FORWARD))  # a new command: flying again
            assert vehicle.step(Command.land()).terminated
