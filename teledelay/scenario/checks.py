"""Validation: each section against the schema, then the checks across keys."""

import copy
import functools
import json
import math

from ..keys import ScenarioError
from ..models.operator import operator_from_section, reference_extremes
from ..recording import load_recording, resolve_path, version
from .arms import check_reach, resolve_arms
from .schema import MAX_DELAY_SAMPLES, MAX_SAMPLES

__all__ = ["check_section", "cross_checks", "sample_count"]


def check_section(name, keys, given, where=None):
    """The typed section: every key that applies, given or defaulted.

    Refuses an unknown key, a bad value, and a key given while the key it depends on
    (``Key.used_when``) has another value; keys that do not apply are left out.
    """
    where = where or name
    if not isinstance(given, dict):
        raise ScenarioError(f"{where}: expected a section (a TOML table), got a value")
    known = {k.name: k for k in keys}
    out = {}
    for key, value in given.items():
        if key not in known:
            raise ScenarioError(
                f"{where}.{key}: unknown key (known: {', '.join(known)})")
        out[key] = known[key].check(value, f"{where}.{key}")
    for k in keys:
        out.setdefault(k.name, copy.deepcopy(k.default))
    for key in given:
        k = known[key]
        if not k.used(out):
            selector, values = k.used_when
            raise ScenarioError(
                f"{where}.{key}: not used with {where}.{selector} = \"{out[selector]}\" "
                f"(it is a key of {' and '.join(chr(34) + v + chr(34) for v in values)})")
    return {k.name: out[k.name] for k in keys if k.used(out)}


def sample_count(simulation):
    """Control samples of a run: ``t = 0, T, 2T, ...`` below ``duration`` (1e-9 slack).

    Saturates at ``MAX_SAMPLES + 1`` (which validation refuses) rather than overflow.
    """
    ratio = simulation["duration"] / simulation["dt"] + 1e-9
    if not ratio < MAX_SAMPLES + 1:
        return MAX_SAMPLES + 1
    return max(1, int(math.floor(ratio)))


def _check_recording(op, folder, l):
    """Resolve ``operator.file`` to an absolute path and check the recording there;
    returns what identifies the version read (its size and modification time)."""
    if not op["file"]:
        raise ScenarioError("operator.file: the recorded reference needs a recording, a "
                            "CSV file t,x,y (or t,x,y,z): the operator.csv of a console "
                            "session")
    op["file"] = resolve_path(op["file"], folder)
    load_recording(op["file"], l)
    return version(op["file"])


@functools.lru_cache(maxsize=256)
def _reference_points(operator_json, duration, stamp=None):
    """Every hand position the reference asks for (cached: sweeps validate many runs;
    ``stamp``: the version of a recording the operator reads)."""
    operator = operator_from_section(json.loads(operator_json))
    return [tuple(p) for p in reference_extremes(operator, duration)]


def cross_checks(sc, folder=None):
    """The checks across keys, in place: fills what depends on other keys (the arms'
    defaults, :func:`.arms.resolve_arms`) and refuses what cannot run together.
    ``folder``: where the scenario file is (URDF paths are relative to it)."""
    simulation = sc["simulation"]
    if simulation["duration"] < simulation["dt"]:
        raise ScenarioError(
            f"simulation.duration: must be >= simulation.dt ({simulation['dt']:g} s), "
            f"got {simulation['duration']:g}")
    n = sample_count(simulation)
    if n > MAX_SAMPLES:
        raise ScenarioError(
            f"simulation.duration: {simulation['duration']:g} s at dt {simulation['dt']:g} s is "
            f"{simulation['duration'] / simulation['dt']:.3g} samples, more than the "
            f"{MAX_SAMPLES} one run may record")
    delay = sc["delay"]
    for fwd, bwd in (("delay.forward", "delay.backward"),
                     ("controller.assumed_forward", "controller.assumed_backward")):
        sec_f, key_f = fwd.split(".")
        sec_b, key_b = bwd.split(".")
        if key_f not in sc[sec_f]:
            continue
        samples = (sc[sec_f][key_f] + sc[sec_b][key_b]) / simulation["dt"]
        if samples > MAX_DELAY_SAMPLES:
            raise ScenarioError(
                f"{fwd}: a round trip of {sc[sec_f][key_f] + sc[sec_b][key_b]:g} s is {samples:.3g} "
                f"samples at dt {simulation['dt']:g} s, more than the {MAX_DELAY_SAMPLES} a run "
                f"may hold in flight")
    if delay["model"] == "varying" and delay["period"] < 2.0 * simulation["dt"]:
        raise ScenarioError(
            f"delay.period: {delay['period']:g} s is shorter than two samples "
            f"({2.0 * simulation['dt']:g} s); the sampled delay could not follow it")
    if delay["loss"] > delay["burst"] / (1.0 + delay["burst"]):
        raise ScenarioError(
            f"delay.loss: {delay['loss']:g} cannot be reached with bursts of "
            f"{delay['burst']:g} packets on average (at most burst / (1 + burst) = "
            f"{delay['burst'] / (1.0 + delay['burst']):.6g}); raise delay.burst")
    if delay["model"] == "varying":
        if delay["min"] > delay["max"]:
            raise ScenarioError(f"delay.min: must be <= delay.max ({delay['max']:g}), "
                                f"got {delay['min']:g}")
        for name in ("forward", "backward"):
            if not delay["min"] <= delay[name] <= delay["max"]:
                raise ScenarioError(
                    f"delay.{name}: the mean delay {delay[name]:g} s must lie within "
                    f"[delay.min, delay.max] = [{delay['min']:g}, {delay['max']:g}] s")
    resolve_arms(sc, folder)
    op = sc["operator"]
    if op["reference"] == "waypoints" and not op["waypoints"]:
        raise ScenarioError("operator.waypoints: the waypoints reference needs at least one row")
    if op["waypoints"]:
        wp = op["waypoints"]
        times = [row[0] for row in wp]
        if times[0] < 0:
            raise ScenarioError("operator.waypoints: times must be >= 0")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ScenarioError("operator.waypoints: times must increase strictly")
    stamp = None
    if op["reference"] == "recorded":
        stamp = _check_recording(op, folder, len(op["target"]))
    points = _reference_points(json.dumps(op, sort_keys=True), simulation["duration"], stamp)
    key = {"waypoints": "operator.waypoints",
           "recorded": "operator.file"}.get(op["reference"], "operator.target")
    check_reach(sc, points, key)

