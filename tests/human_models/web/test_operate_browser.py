"""``hmrcs operate`` in a real browser: headless Chromium (Debian's ``chromium``) driven by
Playwright presses the keys a person would, against the real command line.

The paper's episode: open the page with the token, wait for robot_1's alert at its first trap
(o3/o7 of paper_sim, t ≈ 15 s), take it over (key 1), drive it through the gap with the arrow
keys, hand back (H); then the metrics (1 HT for robot_1, no collision), the recording
(replayed by ``hmrcs eval``'s path with ``--human recorded:FILE`` it gives the same
trajectories, bit for bit) and screenshots (test artifacts, kept in runs/test-artifacts/).
It measures, and prints, the server's tick at 20 Hz (1×, up to robot_1's alert) beside the
step itself, the input latency (key → the step that applied it, as the page sees it
confirmed) at 1× and at 2×, and the page's frame rate (requestAnimationFrame counting).
Also: a joystick drag stays within the rate limit, a wrong token is refused, a second page
is read-only, and closing the controlling page pauses the run.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run "
                                                         "installs it)")

from helpers import ROOT, scene  # noqa: E402

from hmrcs_marl.human_models.web.protocol import RATE_LIMIT_BURST  # noqa: E402

#: Where the screenshots go: a test artifact kept after the run (runs/ is git-ignored;
#: pytest's tmp_path keeps only its last three runs).
ARTIFACTS = ROOT / "runs" / "test-artifacts"


class Operate:
    """``hmrcs operate ... --no-browser --port 0 --json`` in a subprocess; ``url`` from its
    stderr."""

    def __init__(self, *args: str):
        self.proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "hmrcs_marl.cli", "operate", "--port", "0",
             "--no-browser", "--json", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stderr: list[str] = []
        for line in self.proc.stderr:
            self.stderr.append(line)
            found = re.search(r"http://\S+", line)
            if found:
                self.url = found.group(0)
                break
        else:
            raise AssertionError("no URL: " + "".join(self.stderr))

    def result(self, timeout: float = 60) -> dict:
        out, err = self.proc.communicate(timeout=timeout)
        self.stderr.append(err)
        assert self.proc.returncode == 0, "".join(self.stderr)
        return json.loads(out)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def state(page, expr: str):
    return page.evaluate(f"window.hmrcs.state && window.hmrcs.state.{expr}")


def hold(page, keys: set[str], held: set[str]) -> set[str]:
    """Press the keys in ``keys`` that are not held, release those no longer wanted."""
    for k in held - keys:
        page.keyboard.up(k)
    for k in keys - held:
        page.keyboard.down(k)
    return set(keys)


def drive_to(page, robot: int, waypoints: list[tuple[float, float]], timeout: float = 20):
    """Steer with the arrow keys through ``waypoints``, closed loop on the page's state, as a
    person would: a key goes down when the robot is more than 0.15 m off along its axis and
    up again within 0.05 m, looked at every 80 ms."""
    held: set[str] = set()
    deadline = time.monotonic() + timeout
    for wx, wy in waypoints:
        while True:
            assert time.monotonic() < deadline, "the robot did not get through the gap"
            x, y = state(page, f"robots[{robot}].p")
            dx, dy = wx - x, wy - y
            if np.hypot(dx, dy) < 0.25:
                break
            keys = set()
            for d, plus, minus in ((dx, "ArrowRight", "ArrowLeft"), (dy, "ArrowUp", "ArrowDown")):
                key = plus if d > 0 else minus
                if abs(d) > 0.15 or (abs(d) > 0.05 and key in held):
                    keys.add(key)
            held = hold(page, keys, held)
            page.wait_for_timeout(80)
    hold(page, set(), held)


def latencies(page) -> list[float]:
    return page.evaluate("window.hmrcs.stats.latencies.splice(0)")


def pct(values, q) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


@pytest.mark.slow  # (about 35 s: the episode in real time, at 1× to t ≈ 15 s, then 2×)
def test_a_person_helps_robot_1_through_its_first_trap(browser, tmp_path):
    pytest.importorskip("torch")  # (the RLTS)
    from hmrcs_marl.envs.trace import load_trace
    from hmrcs_marl.eval.runner import evaluate
    from hmrcs_marl.human_models.recorded import load_recording

    record, trace = tmp_path / "me.jsonl", tmp_path / "me.npz"
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    run = Operate("--scenario", "paper_sim", "--supervisor", "rlts", "--record", str(record),
                  "--trace", str(trace), "--speed", "2", "--max-cycles", "700")
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 800})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(run.url)
        page.wait_for_function("() => window.hmrcs.scene !== null")
        page.keyboard.press("-")
        page.keyboard.press("-")  # 2× → 1.5× → 1×: the latency at 1×
        page.keyboard.press("Space")
        page.wait_for_function("() => window.hmrcs.state && window.hmrcs.state.running "
                               "&& window.hmrcs.state.speed === 1")
        page.wait_for_function("() => window.hmrcs.state.t > 1.0")  # (past the warm-up)
        latencies(page)
        for _ in range(12):  # a key pressed and released: each change is one input message
            page.keyboard.down("ArrowRight")
            page.wait_for_timeout(90)
            page.keyboard.up("ArrowRight")
            page.wait_for_timeout(90)
        page.wait_for_function("() => window.hmrcs.state.queue.includes(1)", timeout=40_000)
        at_1x = latencies(page)  # (the ticks up to here ran at 20 Hz: 1×)
        page.keyboard.press("+")
        page.keyboard.press("+")  # 2× for the rest
        alert = page.locator("#alert")  # redrawn on the page's next frame: wait for it
        page.wait_for_function(
            "() => document.querySelector('#alert').innerText.includes('robot_1 needs help')")
        assert alert.is_visible()
        assert state(page, "robots[1].op") == "deciding"
        page.keyboard.press("1")  # take it over
        page.wait_for_function("() => window.hmrcs.state.controlled === 1 && "
                               "window.hmrcs.state.robots[1].op === 'human'")
        latencies(page)
        drive_to(page, 1, [(9.3, 7.7), (10.4, 8.6)])  # into the gap, through it
        page.screenshot(path=str(ARTIFACTS / "operate_console.png"))
        drive_to(page, 1, [(11.2, 9.3)])
        at_2x = latencies(page)
        page.keyboard.press("h")  # hand back
        page.wait_for_function("() => window.hmrcs.state.controlled === -1")
        assert state(page, "robots[1].op") != "human"
        page.wait_for_function("() => window.hmrcs.ended", timeout=30_000)
        assert page.locator("#end").is_visible()
        assert "interventions" in page.locator("#result").inner_text()
        page.screenshot(path=str(ARTIFACTS / "operate_end.png"))
        fps = page.evaluate("window.hmrcs.stats.fps")
        assert not errors, errors
        result = run.result()
    finally:
        run.stop()
    robots = result["episodes"][0]["robots"]
    assert robots["robot_1"]["interventions"] == 1
    assert result["episodes"][0]["total"]["collisions"] == 0
    assert result["console"]["rejected_messages"] == 0, "".join(run.stderr)[-3000:]
    _, interventions = load_recording(record)
    assert [iv["robot"] for iv in interventions] == ["robot_1"]
    # the recording, replayed through hmrcs eval's path: the same trajectories, bit for bit
    replay = evaluate("paper_sim", "rlts", f"recorded:{record}", seeds=[0],
                      record_trace=tmp_path / "replay", max_cycles=700)
    assert replay["episodes"][0]["robots"] == robots
    live, again = load_trace(trace), load_trace(tmp_path / "replay" / "trace_seed0.npz")
    assert np.array_equal(live["position"], again["position"])
    assert np.array_equal(live["mode"], again["mode"])

    one = result["console"]["at_speed"]["1"]  # the ticks at 20 Hz
    frame_rates = fps[1:] or fps  # (the first second includes the page's start)

    def p50_99(t: dict) -> str:
        return f"p50 {t['p50']:.2f} ms, p99 {t['p99']:.2f} ms"
    print(f"\nscreenshots: {ARTIFACTS / 'operate_console.png'}, {ARTIFACTS / 'operate_end.png'}")
    print(f"at 20 Hz (1×, {one['ticks']} ticks): the tick beside the step "
          f"{p50_99(one['tick_overhead_ms'])} (goal p99 < 5 ms), of which the state message "
          f"(built, json.dumps, queued) {p50_99(one['state_ms'])}; the step itself "
          f"{p50_99(one['step_ms'])}; each state's send to the page, in its writer, outside "
          f"the tick: {p50_99(result['console']['send_ms'])}")
    print(f"input latency key → applied, confirmed on the page: at 1× p50 {pct(at_1x, 50):.0f} "
          f"ms, p99 {pct(at_1x, 99):.0f} ms ({len(at_1x)} changes; goal < 100 ms); at 2× "
          f"p50 {pct(at_2x, 50):.0f} ms, p99 {pct(at_2x, 99):.0f} ms ({len(at_2x)} changes); "
          f"server: a new input's arrival → its step at 1× {p50_99(one['input_to_step_ms'])}")
    print(f"page frame rate: median {np.median(frame_rates):.0f} fps, lowest "
          f"{min(frame_rates):.0f} fps over {len(frame_rates)} s (goal >= 30)")
    assert len(at_1x) >= 12 and len(at_2x) >= 2 and len(frame_rates) >= 5
    assert one["ticks"] >= 200


@pytest.mark.slow  # (about 15 s: the command's start, then 5 s of dragging)
def test_dragging_the_joystick_drives_the_robot_within_the_rate_limit(browser, tmp_path):
    """A drag fires a pointermove per frame or more; the page sends the latest position at
    most pad_hz times a second, so no input is rejected and the robot goes where dragged.
    What is asserted is that behaviour, never how fast this machine's timers fire."""
    trap = tmp_path / "trap.toml"
    trap.write_text(scene("trap"), encoding="utf-8")
    run = Operate("--scenario", str(trap), "--supervisor", "fsa", "--speed", "1",
                  "--max-cycles", "200")
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 800})
        page.goto(run.url)
        page.wait_for_function("() => window.hmrcs.scene !== null")
        page.keyboard.press("Space")
        page.wait_for_function("() => window.hmrcs.state && window.hmrcs.state.queue.includes(0)")
        page.keyboard.press("0")
        page.wait_for_function("() => window.hmrcs.state.controlled === 0")
        x0 = state(page, "robots[0].p[0]")
        box = page.locator("#joystick").bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(cx + 40, cy)
        page.mouse.down()  # (the pad captures the pointer)
        # the drag: small circles right of the centre, fired in the page. It opens with a
        # burst of 3 × the server's bucket at once (no timer involved: the moves alone would
        # pass the rate limit however fast this machine is), then goes on 4 moves a timer
        # tick for 5 s. (Playwright's mouse.move takes ~25 ms a step here.)
        moves, sent = page.evaluate("""([x, y, burst]) => new Promise((done) => {
          const pad = document.getElementById("joystick"), t0 = performance.now();
          const sent0 = window.hmrcs.stats.sent;
          let k = 0;
          const move = () => {
            pad.dispatchEvent(new PointerEvent("pointermove", { bubbles: true, pointerId: 1,
              clientX: x + 8 * Math.cos(0.7 * k), clientY: y + 8 * Math.sin(0.7 * k) }));
            k++;
          };
          for (let j = 0; j < burst; j++) move();
          const id = setInterval(() => {
            for (let j = 0; j < 4; j++) move();
            if (performance.now() - t0 > 5000) {
              clearInterval(id); done([k, window.hmrcs.stats.sent - sent0]);
            }
          }, 1000 / 72);
        })""", [cx + 40, cy, 3 * RATE_LIMIT_BURST])
        page.mouse.up()
        x1 = state(page, "robots[0].p[0]")
        log = page.evaluate("window.hmrcs.log")
        page.keyboard.press("h")
        page.wait_for_function("() => window.hmrcs.ended", timeout=30_000)
        result = run.result()
    finally:
        run.stop()
    assert not [t for t in log if "rejected" in t], log
    assert result["console"]["rejected_messages"] == 0
    assert x1 > x0 + 1.0  # 5 s to the right at up to 0.6 m/s
    assert moves >= 3 * RATE_LIMIT_BURST and sent < moves  # coalesced: fewer sends than moves
    print(f"\njoystick drag: {moves} pointermoves, {sent} messages sent, x {x0:.2f} → "
          f"{x1:.2f} m, no message rejected")


@pytest.mark.slow  # (about 12 s: mostly the command's start)
def test_the_console_refuses_a_wrong_token_watchers_are_read_only_and_leaving_pauses(
        browser, tmp_path):
    trap = tmp_path / "trap.toml"
    trap.write_text(scene("trap"), encoding="utf-8")
    run = Operate("--scenario", str(trap), "--supervisor", "fsa", "--speed", "2",
                  "--max-cycles", "400")
    try:
        bad = browser.new_page()
        response = bad.goto(run.url.split("?")[0] + "?token=wrong")
        assert response.status == 403 and "session token" in bad.content()
        bad.close()
        first, second = browser.new_page(), browser.new_page()
        for p in (first, second):
            p.goto(run.url)
            p.wait_for_function("() => window.hmrcs.state !== null")
        assert first.locator("#role").inner_text() == "you control this run"
        assert second.locator("#role").inner_text() == "watching (read-only)"
        second.keyboard.press("Space")  # a watcher cannot start the run
        second.wait_for_function("() => window.hmrcs.log.some(t => t.includes('read-only'))")
        assert not state(second, "running")
        first.keyboard.press("Space")
        second.wait_for_function("() => window.hmrcs.state.running && window.hmrcs.state.step > 5")
        first.close()  # the person's page goes away: the run pauses
        second.wait_for_function("() => !window.hmrcs.state.running")
        # the status line is redrawn on the page's next frame, not with the state: wait for it
        second.wait_for_function(
            "() => document.querySelector('#status').innerText.includes('no controlling page')")
        t = state(second, "t")
        second.wait_for_timeout(500)
        assert state(second, "t") == t
        second.locator("#claim").click()  # the watcher takes control: the run goes on
        second.wait_for_function(f"() => window.hmrcs.state.running && window.hmrcs.state.t > {t}")
        second.close()
    finally:
        run.stop()
