"""Scenario and spec files a test writes, and the robot rows of a hand-made scene."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any


def write_text(folder: Path, text: str, name: str = "spec.toml") -> Path:
    """``text`` written to ``folder/name`` (a sweep spec, a scenario): its path."""
    path = folder / name
    path.write_text(text)
    return path


def toml_value(v: Any) -> str:
    """One value as TOML: a bool, a number, a string or a list of them."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    return "[" + ", ".join(toml_value(x) for x in v) + "]"


def write_toml(path: Path, data: dict[str, Any]) -> Path:
    """Scenario data (``Scenario.to_dict()``) as TOML text: tables, arrays of tables."""
    lines = []
    for key, value in data.items():
        if isinstance(value, list) and not (value and isinstance(value[0], dict)):
            lines.append(f"{key} = {toml_value(value)}")
    for key, value in data.items():
        if isinstance(value, dict):
            lines.append(f"[{key}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in value.items() if v is not None]
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            for row in value:
                lines.append(f"[[{key}]]")
                lines += [f"{k} = {toml_value(v)}" for k, v in row.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def shipped_text(name: str = "paper_sim") -> str:
    """The text of a shipped scenario file (``hmrcs_marl/scenarios/<name>.toml``)."""
    return (resources.files("hmrcs_marl.scenarios") / f"{name}.toml").read_text()


def short_scenario(tmp_path: Path, seconds: float = 1.0, name: str = "short_sim") -> Path:
    """paper_sim with a horizon of ``seconds`` (20 steps a second): a whole short episode."""
    text = shipped_text("paper_sim")
    text = text.replace('name = "paper_sim"', f'name = "{name}"')
    text = text.replace("horizon = 100.0", f"horizon = {seconds}")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def robot(start: tuple[float, float], velocity: tuple[float, float] = (0.0, 0.0)) -> dict:
    """A robot whose motion task starts at its start (``velocity`` 0: it stays there)."""
    start = [float(start[0]), float(start[1])]
    target = [start[0] + 100.0 * velocity[0], start[1] + 100.0 * velocity[1]]
    return {"start": start, "target": target, "motion_offset": start,
            "motion_velocity": [float(velocity[0]), float(velocity[1])]}
