"""The operator console's page in a real browser (Debian's Chromium, driven by Playwright)
against the real server (:class:`~hmrcs_marl.human_models.web.server.Console`), fed the
states a run would send, so each case is exact and takes a second:

- every string a scenario, a recording or a knowledge base can carry (the scenario's name,
  its order and operator-stack names, the supervisor's and human's labels, the reasons and
  notes) is shown as text and runs nothing; the page's CSP blocks inline script even when
  markup does get in;
- what the page says while the knowledge base memorizes a hand-back, once the server has
  stopped, to a watcher (controls off), and when a robot's distress flickers (one alert);
- the end overlay's Table 2 row fits a 1400×900 window.

The whole run through ``hmrcs operate`` (key presses, the episode): ``test_operate_browser``.
"""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (.ci/run "
                                                         "installs it)")

from helpers import ROOT  # noqa: E402

from hmrcs_marl.config import load_scenario  # noqa: E402
from hmrcs_marl.human_models.base import DECIDING, HUMAN, IDLE, MEMORY  # noqa: E402
from hmrcs_marl.human_models.web.operator import scene_of  # noqa: E402
from hmrcs_marl.human_models.web.protocol import ALERT_HOLD_S, state_message  # noqa: E402
from hmrcs_marl.human_models.web.server import Console  # noqa: E402
from hmrcs_marl.metrics import METRICS  # noqa: E402

ARTIFACTS = ROOT / "runs" / "test-artifacts"


def payload(tag: str) -> str:
    """Markup that, put into the page as HTML, sets ``window.__xss_<tag>``."""
    return f'<img src=x onerror="window.__xss_{tag}=1"><script>window.__xss_{tag}=2</script>'


HOSTILE = f"""\
help_orders = ["WT"]
[scenario]
name = {json.dumps(payload("name"))}
sampling_frequency = 20.0
horizon = 30.0
[orders]
MT = ["motion", "obstacle"]
OT = ["obstacle", "motion"]
WT = ["obstacle", "hold"]
{json.dumps(payload("order"))} = ["motion", "obstacle"]
[operator_stacks]
HT = ["human", "obstacle"]
KT = ["memory", "obstacle"]
{json.dumps(payload("stack"))} = ["human", "obstacle"]
[[robots]]
start = [7.3, 7.7]
target = [18.0, 7.7]
motion_offset = [9.6, 7.7]
motion_velocity = [0.3, 0.0]
[[robots]]
start = [7.3, 3.7]
target = [18.0, 3.7]
motion_offset = [9.6, 3.7]
motion_velocity = [0.3, 0.0]
[[obstacles]]
position = [8.8, 6.2]
[[obstacles]]
position = [8.8, 9.2]
"""


@pytest.fixture
def console(tmp_path):
    path = tmp_path / "hostile.toml"
    path.write_text(HOSTILE, encoding="utf-8")
    sc = load_scenario(path)
    c = Console(port=0)
    c.reset_episode(scene_of(sc, supervisor=f"rlts:{payload('supervisor')}.pt",
                             human=payload("human"), seed=0), len(sc.robots), sc.dt)
    c.start_in_thread()
    c.sc = sc
    yield c
    c.stop_thread()


def state(c: Console, t: float, *, op=(IDLE, IDLE), distress=(False, False), controlled=-1,
          modes=("MT", "MT"), notes=()) -> dict:
    """A state message as :mod:`hmrcs_marl.eval.operate` builds it, for two robots."""
    op, distress = np.array(op), np.array(distress)
    since = np.where(distress, 0.0, np.nan)
    s = state_message(t, int(round(t / 0.05)), np.array([[8.0, 7.7], [8.0, 3.7]]),
                      np.array([[9.6, 7.7], [9.6, 3.7]]), list(modes), op, np.zeros(2),
                      distress, np.where(distress, t, 0.0), since, np.ones(2, bool),
                      {"wait_s": np.zeros(2), "ht": np.zeros(2, int), "kt": np.zeros(2, int),
                       "kb_memory": np.full(2, -1)}, np.ones(2, bool), controlled,
                      np.zeros(2), 1.0)
    return s | {"notes": list(notes), "steps": 600}


def publish(c: Console, s: dict) -> None:
    c.publish_threadsafe(s)
    time.sleep(0.05)


def open_page(browser, c: Console, **kw):
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(c.url)
    page.wait_for_function("() => window.hmrcs.scene !== null")
    return page, errors


def redrawn(page, selector: str, text: str) -> None:
    """Wait for the panel's next frame to show ``text`` in ``selector``."""
    try:
        page.wait_for_function("([s, t]) => document.querySelector(s).innerText.includes(t)",
                               arg=[selector, text], timeout=10_000)
    except sync_api.TimeoutError:
        shown = page.locator(selector).inner_text()
        raise AssertionError(f"{selector} does not show {text!r}: {shown!r}") from None


def xss_flags(page) -> list[str]:
    return page.evaluate("Object.keys(window).filter(k => k.startsWith('__xss'))")


def test_strings_from_files_are_shown_as_text_and_run_nothing(browser, console):
    sc = console.sc
    page, errors = open_page(browser, console)
    publish(console, state(console, 0.5, modes=(sc.mode_names[3], "OT"),
                           notes=[payload("note")]))
    redrawn(page, "#log", "window.__xss_note")
    console.busy = payload("reason")  # (a reason the page shows in its status line)
    publish(console, state(console, 0.55, modes=(sc.mode_names[3], "OT")))
    redrawn(page, "#status", "window.__xss_reason")
    assert payload("order") in page.locator("#robots").inner_text()  # robot_0's mode chip
    console.busy = None
    console.finish({"episodes": [{"robots": {payload("robot"): {"interventions": 1}},
                                  "total": {"interventions": 1}}],
                    "metrics": [{"name": payload("metric"), "unit": payload("unit"),
                                 "description": payload("description")}]})
    page.wait_for_function("() => window.hmrcs.ended")
    redrawn(page, "#result", "window.__xss_unit")  # (the names may wrap at "_")
    assert xss_flags(page) == []  # nothing ran
    assert page.locator("img, #legend script, #result script").count() == 0
    assert payload("name") in page.locator("#who").inner_text()
    assert payload("supervisor") in page.locator("#who").inner_text()
    assert payload("human") in page.locator("#who").inner_text()
    legend = page.locator("#legend").inner_text()
    assert payload("order") in legend and payload("stack") in legend
    assert payload("robot") in page.locator("#result").inner_text()
    # defence in depth: markup put in by hand still runs no inline handler (the CSP)
    page.evaluate("document.body.insertAdjacentHTML('beforeend', "
                  "'<img src=x onerror=\"window.__xss_inline=1\">')")
    page.wait_for_timeout(300)
    assert xss_flags(page) == []
    assert any("Content Security Policy" in e for e in errors), errors
    page.close()


def test_while_the_knowledge_base_memorizes_the_page_says_so(browser, console):
    page, errors = open_page(browser, console)
    publish(console, state(console, 1.0, op=(HUMAN, IDLE), distress=(True, False),
                           controlled=0, modes=("HT", "MT")))
    redrawn(page, "#alert", "you drive robot_0")
    console.busy = "the knowledge base is memorizing the intervention (training its LSTM)…"
    publish(console, console.last_state)
    redrawn(page, "#alert", "knowledge base is memorizing")
    assert "H to hand back" not in page.locator("#alert").inner_text()
    row = page.locator("#robots tbody tr").nth(0).inner_text()
    assert "handed back: memorizing" in row and "you drive" not in row
    assert page.locator("#play").inner_text() != "▶ start"
    assert page.locator("#play").is_disabled()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console_memorizing.png"))
    console.busy = None
    publish(console, state(console, 1.05, op=(MEMORY, IDLE), modes=("KT", "MT")))
    redrawn(page, "#robots", "memory drives (KT)")
    chip = page.locator("#robots tbody tr").nth(0).locator(".chip")
    colour = chip.evaluate("e => getComputedStyle(e).color")
    assert colour == "rgb(0, 0, 0)", colour  # KT's green: black text reads better than white
    assert not errors, errors
    page.close()


def test_a_flickering_distress_and_a_hand_back_raise_no_new_alert(browser, console):
    """robot_1's distress comes and goes every 0.5 s (paper_experiment's robots 0 and 2
    did): one alert, not one per flicker; robot_0 asks again a step after its hand-back: no
    alert either. After ALERT_HOLD_S without asking, a new distress alerts again."""
    page, _ = open_page(browser, console)
    t = 0.0
    for k in range(8):
        t += 0.5
        asking = k % 2 == 0
        publish(console, state(console, t, op=(IDLE, DECIDING if asking else IDLE),
                               distress=(False, asking)))
    page.wait_for_function(f"() => window.hmrcs.state.t === {t}")
    log = page.evaluate("window.hmrcs.log")
    assert log.count("robot_1 needs help") == 1, log
    t += 0.5
    publish(console, state(console, t, op=(HUMAN, IDLE), distress=(True, False),
                           controlled=0))
    t += 0.05  # handed back; robot_0 still asks for a step
    publish(console, state(console, t, op=(DECIDING, IDLE), distress=(True, False)))
    page.wait_for_function(f"() => window.hmrcs.state.t === {t}")
    assert "robot_0 needs help" not in page.evaluate("window.hmrcs.log")
    t += ALERT_HOLD_S + 0.5
    publish(console, state(console, t, op=(IDLE, DECIDING), distress=(False, True)))
    page.wait_for_function(f"() => window.hmrcs.state.t === {t}")
    assert page.evaluate("window.hmrcs.log").count("robot_1 needs help") == 2
    page.close()


def test_a_watcher_sees_its_controls_off_and_a_stopped_server_is_not_running(browser,
                                                                              console):
    first, _ = open_page(browser, console)
    second, _ = open_page(browser, console)
    console.started = True
    publish(console, state(console, 0.5))
    for p in (first, second):
        p.wait_for_function("() => window.hmrcs.state !== null && window.hmrcs.role !== null")
    redrawn(second, "#role", "watching")
    for button in ("#play", "#slower", "#faster", "#handback"):
        assert second.locator(button).is_disabled(), button
        assert first.locator(button).is_enabled(), button
    console.stop_thread()  # the command stopped (Ctrl-C): the pages' connections close
    for p in (first, second):
        p.wait_for_function("() => window.hmrcs.closed")
        redrawn(p, "#status", "disconnected")
        assert "running" not in p.locator("#status").inner_text()
        assert p.locator("#play").is_disabled()
    first.close()
    second.close()


def test_the_end_overlay_fits_the_window(browser, console):
    page, _ = open_page(browser, console)
    robots = {f"robot_{i}": {m.name: 1.2345 for m in METRICS} for i in range(3)}
    console.finish({"episodes": [{"robots": robots, "total": robots["robot_0"]}],
                    "metrics": [{"name": m.name, "unit": m.unit, "description": m.description}
                                for m in METRICS]})
    page.wait_for_function("() => window.hmrcs.ended")
    box = page.locator(".end-box").bounding_box()
    assert box["x"] >= 0 and box["y"] >= 0
    assert box["x"] + box["width"] <= 1400 and box["y"] + box["height"] <= 900, box
    # every column can be reached (scrolled into view inside the box) and reads
    last = page.locator("#result tr").first.locator("th").last
    last.scroll_into_view_if_needed()
    lb = last.bounding_box()
    assert lb["x"] + lb["width"] <= 1400 and last.inner_text().replace("\u200b", "") == (
        f"{METRICS[-1].name}" + (f" ({METRICS[-1].unit})" if METRICS[-1].unit else ""))
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "console_end.png"))
    page.close()
