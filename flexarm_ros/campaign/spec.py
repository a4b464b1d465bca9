"""
Campaign specs: what a detector study runs, validated before any run starts.

A campaign spec (YAML, see ``config/campaigns/``) names a base scenario, the
number of runs and a seed, the distributions the runs are drawn from (the
event: actuator faults of every mode on either motor, collisions on either
link at any position; its start time and size; the sensor profile and the
noise seeds) and the detector settings to compare (monitor threshold x dwell
grid, observer eta and sigma). :func:`expand` turns it into plain scenario
dicts, one per run: each is reproducible on its own with ``flexarm-sim``.

The spec is a pydantic v2 model (unknown keys refused, every number
range-checked); :func:`load_spec` reports the first error as
``key.path: message (in FILE)``, like the scenario loader.
"""

import functools
import math
import os
import typing

import numpy as np
import pydantic
from pydantic import AfterValidator, BaseModel, ConfigDict, Field
import yaml

from flexarm_ros.core import yamlsafe
from flexarm_ros.core.params import CONFIG_DIR, MODEL_KEYS
from flexarm_ros.core.scenario import (
    load_scenario, scenario_from_dict, ScenarioError, SENSOR_PROFILES)

__all__ = ['CampaignSpec', 'SpecError', 'expand', 'load_spec', 'spec_from_dict',
           'FAULT_MODES', 'EVENT_KINDS']

#: Fault modes (the scenario schema's) and event kinds a campaign draws from.
FAULT_MODES = ('efficiency', 'stuck', 'zero', 'bias')
EVENT_KINDS = ('none', 'actuator_fault', 'collision')


class SpecError(ValueError):
    """An invalid campaign spec; the message starts with the key path."""

    def __init__(self, message, key=None, source=None):
        super().__init__(message)
        self.key = key
        self.source = source


class _Model(BaseModel):
    model_config = ConfigDict(extra='forbid', frozen=True)


Range = typing.Tuple[float, float]


def _range(lo=-math.inf, hi=math.inf):
    """Return a ``[a, b]`` range type whose bounds must lie within ``[lo, hi]``."""
    return typing.Annotated[Range, AfterValidator(functools.partial(_check_range, lo=lo, hi=hi))]


def _check_range(value, lo=-math.inf, hi=math.inf):
    a, b = value
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError('bounds must be finite numbers')
    if a > b:
        raise ValueError(f'empty range [{a:g}, {b:g}]: the lower bound is above the upper')
    if a < lo or b > hi:
        raise ValueError(f'range [{a:g}, {b:g}] must lie within [{lo:g}, {hi:g}]')
    return (float(a), float(b))


class FaultDist(_Model):
    """Distribution of an actuator fault (uniform draws)."""

    motors: typing.List[typing.Literal[1, 2]] = Field([1, 2], min_length=1,
                                                      description='motors a fault may hit')
    modes: typing.List[typing.Literal[FAULT_MODES]] = Field(
        list(FAULT_MODES), min_length=1, description='fault modes drawn from')
    efficiency: _range(0.0, 1.0) = Field((0.0, 0.8),
                                         description='efficiency range (mode efficiency)')
    bias: _range(0.0) = Field((0.2, 1.0),
                              description='|bias| range [N m] (mode bias; sign random)')
    duration: typing.Optional[_range(1e-3)] = Field(
        None, description='fault duration range [s]; null: until the end of the run')


class CollisionDist(_Model):
    """Distribution of a collision (uniform draws; direction uniform on the circle)."""

    links: typing.List[typing.Literal[1, 2]] = Field([1, 2], min_length=1)
    position: _range(0.0, 1.0) = Field((0.2, 1.0), description='fraction of the link length')
    force: _range(0.0) = Field((0.5, 3.0), description='force magnitude [N]')
    duration: _range(1e-3) = Field((0.5, 3.0), description='contact duration [s]')
    mapping: typing.Literal['paper', 'full'] = 'paper'


class EventDist(_Model):
    """Which event a run gets and when it starts."""

    kinds: typing.Dict[typing.Literal[EVENT_KINDS], float] = Field(
        {'none': 0.2, 'actuator_fault': 0.4, 'collision': 0.4},
        description='weights of the event kinds (none: a nominal run, for false alarms)')
    start: _range(0.0) = Field((10.0, 20.0), description='event start time range [s]')
    actuator_fault: FaultDist = FaultDist()
    collision: CollisionDist = CollisionDist()

    @pydantic.field_validator('kinds')
    @classmethod
    def _kinds(cls, v):
        if not v or any(not (w >= 0.0 and math.isfinite(w)) for w in v.values()) \
                or sum(v.values()) <= 0.0:
            raise ValueError('weights must be finite, >= 0, and not all 0')
        return v


class SensorDist(_Model):
    """Sensor profiles drawn from; each run gets its own noise seed."""

    profiles: typing.List[str] = Field(['realistic'], min_length=1)

    @pydantic.field_validator('profiles')
    @classmethod
    def _profiles(cls, v):
        for name in v:
            if name not in SENSOR_PROFILES:
                raise ValueError(f'unknown sensor profile {name!r} (known: '
                                 f"{', '.join(SENSOR_PROFILES)})")
        return v


def _positive_values(v, what):
    """Return the finite values > 0 of a grid list, sorted without repeats."""
    if any(not (x > 0 and math.isfinite(x)) for x in v):
        raise ValueError(f'{what} must be finite and > 0')
    return sorted({float(x) for x in v})


def _dwell_values(v):
    """Return the finite dwells >= 0 of a grid list, sorted without repeats."""
    if any(not (x >= 0 and math.isfinite(x)) for x in v):
        raise ValueError('dwells must be finite and >= 0')
    return sorted({float(x) for x in v})


class DetectorGrid(_Model):
    """Monitor settings compared on every run (each pair re-run on the run's epsilon)."""

    threshold: typing.List[float] = Field([0.05], min_length=1, description='eps bar [rad^2]')
    dwell: typing.List[float] = Field([1.5], min_length=1, description='t_d [s]')

    _thr = pydantic.field_validator('threshold')(
        classmethod(lambda cls, v: _positive_values(v, 'thresholds')))
    _dwell = pydantic.field_validator('dwell')(classmethod(lambda cls, v: _dwell_values(v)))


class ResidualGrid(_Model):
    """The residual detector's settings compared: threshold scales x dwells."""

    scale: typing.List[float] = Field([1.0], min_length=1,
                                      description='multipliers of monitor.residual_threshold')
    dwell: typing.List[float] = Field([0.05], min_length=1, description='dwell [s]')

    _scale = pydantic.field_validator('scale')(
        classmethod(lambda cls, v: _positive_values(v, 'scales')))
    _dwell = pydantic.field_validator('dwell')(classmethod(lambda cls, v: _dwell_values(v)))


class ObserverGrid(_Model):
    """Observer settings compared (each combination is a simulation of its own)."""

    eta: typing.Optional[typing.List[float]] = Field(None, min_length=1)
    sigma: typing.Optional[typing.List[float]] = Field(None, min_length=1)

    @pydantic.field_validator('eta', 'sigma')
    @classmethod
    def _positive(cls, v):
        if v is not None and any(not (x > 0 and math.isfinite(x)) for x in v):
            raise ValueError('values must be finite and > 0')
        return v


class CampaignSpec(_Model):
    """A detector campaign (see the module docstring)."""

    name: str = Field(..., min_length=1, pattern=r'^[A-Za-z0-9_.-]+$')
    description: str = ''
    base: str = Field(..., description='base scenario: a name of config/scenarios or a file')
    runs: int = Field(..., ge=1, le=1_000_000)
    seed: int = Field(0, ge=0)
    duration: typing.Optional[float] = Field(None, gt=0.0, le=3600.0,
                                             description='run length [s] (default: the base)')
    dt: typing.Optional[float] = Field(None, gt=0.0, le=0.1)
    attribution_window: float = Field(5.0, ge=0.0)
    events: EventDist = EventDist()
    sensors: SensorDist = SensorDist()
    detector: DetectorGrid = DetectorGrid()
    residual: typing.Optional[ResidualGrid] = Field(
        None, description="the residual detector's grid (None: not run)")
    observer: ObserverGrid = ObserverGrid()
    model_perturbation: typing.Dict[str, float] = Field(
        {}, description='plant model mismatch: key -> largest relative change (0.05 = '
                        '+-5 %, uniform), the observer and controller keep the nominal model')

    @pydantic.field_validator('model_perturbation')
    @classmethod
    def _perturbation(cls, v):
        for key, rel in v.items():
            if key not in MODEL_KEYS:
                raise ValueError(f"unknown model key {key!r} (known: {', '.join(MODEL_KEYS)})")
            if not (0.0 <= rel < 1.0 and math.isfinite(rel)):
                raise ValueError(f'{key}: the relative change must be in [0, 1), got {rel!r}')
        return v


def _error_message(exc, source):
    err = exc.errors()[0]
    key = '.'.join(str(p) for p in err['loc']) or '<top>'
    msg = err['msg']
    if err['type'] == 'extra_forbidden':
        msg = 'unknown key'
    elif err['type'] == 'missing':
        msg = 'missing required key'
    msg = msg.replace('Value error, ', '')
    return SpecError(f'{key}: {msg} (in {source})', key, source)


def spec_from_dict(data, source='<dict>'):
    """
    Validate a campaign spec mapping, including what needs the base scenario.

    Raises
    ------
    SpecError
        The first problem, as ``key.path: message (in source)``.

    """
    if not isinstance(data, dict):
        raise SpecError(f'<top>: expected a mapping, got {type(data).__name__} (in {source})',
                        None, source)
    try:
        spec = CampaignSpec.model_validate(data)
    except pydantic.ValidationError as exc:
        raise _error_message(exc, source) from None
    base = _base_path(spec.base, source)
    try:
        scenario = load_scenario(base)
    except ScenarioError as exc:
        raise SpecError(f'base: {exc} (in {source})', 'base', source) from None
    duration = spec.duration or scenario.duration
    if spec.events.start[1] >= duration:
        raise SpecError(f'events.start: the latest start {spec.events.start[1]:g} s must be '
                        f'before the end of the run ({duration:g} s) (in {source})',
                        'events.start', source)
    if (spec.events.kinds.get('collision', 0) > 0
            and spec.events.start[0] + spec.events.collision.duration[0] > duration):
        raise SpecError(f'events.collision.duration: no collision fits in the run: the '
                        f'earliest start plus the shortest duration exceed {duration:g} s '
                        f'(in {source})', 'events.collision.duration', source)
    return spec


def _base_path(base, source):
    """Resolve a base given as a relative file path against the spec's directory."""
    if source and source != '<dict>' and (base.endswith('.yaml') or os.sep in base):
        candidate = os.path.join(os.path.dirname(os.path.abspath(source)), base)
        if os.path.exists(candidate):
            return candidate
    return base


#: The shipped campaign specs (``flexarm-campaign paper_detector`` finds one by name).
CAMPAIGN_DIR = os.path.join(CONFIG_DIR, 'campaigns')


def resolve_spec(name):
    """Return the file of a spec: an existing path, else a bare name in :data:`CAMPAIGN_DIR`."""
    if os.path.exists(name) or os.sep in name:
        return name
    base = name if name.endswith('.yaml') else f'{name}.yaml'
    return os.path.join(CAMPAIGN_DIR, base)


def load_spec(path):
    """Read and validate a campaign spec file; returns ``(spec, base scenario path or name)``."""
    path = resolve_spec(str(path))
    try:
        with open(path, 'r', encoding='utf-8') as stream:
            data = yamlsafe.safe_load(stream.read())
    except FileNotFoundError:
        raise SpecError(f'{path}: campaign spec not found', None, path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f'{path}: cannot read campaign spec: {exc}', None, path) from None
    except yaml.YAMLError as exc:  # yamlsafe's YamlLoadError is one (bombs, size, depth)
        raise SpecError(f'{path}: not a valid YAML campaign spec: {exc}', None, path) from None
    spec = spec_from_dict(data, source=str(path))
    return spec, _base_path(spec.base, str(path))


def observer_variants(spec):
    """List the observer settings compared (``{'eta': .., 'sigma': ..}`` overrides)."""
    etas = spec.observer.eta or [None]
    sigmas = spec.observer.sigma or [None]
    return [{k: v for k, v in (('eta', e), ('sigma', s)) if v is not None}
            for e in etas for s in sigmas]


def _draw_event(rng, dist, duration):
    kinds = list(dist.kinds)
    weights = np.array([dist.kinds[k] for k in kinds], dtype=float)
    kind = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
    start = float(rng.uniform(*dist.start))
    if kind == 'none':
        return kind, []
    if kind == 'actuator_fault':
        fd = dist.actuator_fault
        mode = fd.modes[int(rng.integers(len(fd.modes)))]
        event = {'type': 'actuator_fault', 'start': round(start, 6),
                 'motor': int(fd.motors[int(rng.integers(len(fd.motors)))]), 'mode': mode}
        end = None if fd.duration is None else start + float(rng.uniform(*fd.duration))
        if mode == 'efficiency':
            event['efficiency'] = round(float(rng.uniform(*fd.efficiency)), 6)
        elif mode == 'bias':
            sign = 1.0 if rng.random() < 0.5 else -1.0
            event['bias'] = round(sign * float(rng.uniform(*fd.bias)), 6)
        event['end'] = None if end is None or end >= duration else round(end, 6)
        return kind, [event]
    cd = dist.collision
    magnitude = float(rng.uniform(*cd.force))
    angle = float(rng.uniform(0.0, 2.0 * math.pi))
    end = min(start + float(rng.uniform(*cd.duration)), duration)
    event = {'type': 'collision', 'start': round(start, 6), 'end': round(end, 6),
             'link': int(cd.links[int(rng.integers(len(cd.links)))]),
             'position': round(float(rng.uniform(*cd.position)), 6),
             'force': [round(magnitude * math.cos(angle), 6),
                       round(magnitude * math.sin(angle), 6)],
             'mapping': cd.mapping}
    return kind, [event]


def expand(spec, base):
    """
    List the runs of a campaign: ``(run_id, scenario dict, facts)``.

    Run ``i`` draws from ``numpy.random.default_rng([seed, i])``: the same
    spec gives the same runs, and run ``i`` does not depend on how many
    runs there are. Each observer variant of :func:`observer_variants` is a
    run of its own (same draws, ids ``NNNNNN-oJ``).
    """
    base_sc = load_scenario(base)
    data = base_sc.to_dict()
    duration = spec.duration or base_sc.duration
    data['duration'] = duration
    if spec.dt:
        data['dt'] = spec.dt
    variants = observer_variants(spec)
    runs = []
    for i in range(spec.runs):
        rng = np.random.default_rng([spec.seed, i])
        kind, events = _draw_event(rng, spec.events, duration)
        profile = spec.sensors.profiles[int(rng.integers(len(spec.sensors.profiles)))]
        noise_seed = int(rng.integers(0, 2**31 - 1))
        mismatch = {key: round(100.0 * float(rng.uniform(-rel, rel)), 6)
                    for key, rel in sorted(spec.model_perturbation.items())}
        for j, variant in enumerate(variants):
            sc = dict(data)
            sc['name'] = f'{spec.name}-{i:06d}' + (f'-o{j}' if len(variants) > 1 else '')
            sc['description'] = f'run {i} of campaign {spec.name} (seed {spec.seed})'
            sc['events'] = events
            sc['sensors'] = {'profile': profile, 'seed': noise_seed}
            if variant:
                sc['observer'] = dict(data.get('observer', {}), **variant)
            if mismatch:
                sc['plant_model'] = {key: f'{pct:+.6g} %' for key, pct in mismatch.items()}
            facts = {'run': i, 'observer_variant': j, 'kind': kind, 'profile': profile,
                     'noise_seed': noise_seed, **{f'observer_{k}': v for k, v in variant.items()},
                     **{f'plant_{key}_percent': pct for key, pct in mismatch.items()}}
            runs.append((sc['name'], sc, facts))
    return runs


def check_runs(runs):
    """Validate every run's scenario before any starts (raises :class:`SpecError`)."""
    for run_id, sc, _ in runs:
        try:
            scenario_from_dict(sc, source=f'campaign run {run_id}')
        except ScenarioError as exc:
            raise SpecError(str(exc), exc.key, run_id) from None
