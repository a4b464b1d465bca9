"""
Floor baselines of the node-graph benchmark: the simplest rclpy programs doing the graph's job.

Each chain runs one OS process per hop, started with :mod:`subprocess`
(``python bench/floor.py --role ROLE ...``), on rclpy's EventsExecutor spun
by a ``spin_once(timeout_sec=0.1)`` loop. Every subscription is raw
(``raw=True``: the callback gets the serialized CDR bytes) and every message
is published from bytes serialized once (``Publisher.publish(bytes)``), with
``header.stamp`` (or the Clock's time) patched in place at CDR offset 4, so
that the receiver knows which sample ``k`` it answers (``sec = k // rate``,
``nanosec`` the rest). A callback that answers does a fixed Python workload,
:data:`WORK_ITERS` iterations of a loop (about 25 us on an idle core of this
machine; ``work_us=`` calibrates the count instead). The count is fixed rather
than calibrated per run: on this shared machine the time of one iteration
moves by 2x with what runs beside it (a calibration gave 115 to 320
iterations for 25 us), and the floor should do the same work in every run;
each run reports the fastest time of its workload measured at its start
(``work_us_fastest``).

Chains (:data:`CHAINS`):

``minimal``
    plant -> observer -> controller -> plant over ``encoders``,
    ``estimated_encoders``, ``torque_command`` (the JointState sizes of the
    suite: 2 positions, 2 positions, 2 efforts).
``full``
    the same three processes with the suite's message volume (the plant 6
    topics per step, the observer 2, the controller 2) plus a ``monitor``
    process (subscribes to ``encoders`` and ``estimated_encoders``,
    publishes 3 topics).
``full+recorder``
    ``full`` plus a ``recorder`` process subscribing to all 13 topics (raw,
    depth 1000, the publishers' reliability) whose callbacks append the bytes
    to a list, like a naive recorder; it reports what it received.

Modes:

``realtime``
    the plant publishes sample ``k`` on a 1 kHz (``rate_hz``) steady-clock
    timer, all topics best effort keep last 10. The figures count the samples
    after a warm-up (``warmup_s``): a command is late when it arrives more than
    one period after its sample was published, missing when it never arrives
    (``late_pct``, ``missing_pct``, ``late_or_missing_pct``); the latency is the
    plant's wall receive time of the command of ``k`` minus the publish time
    of sample ``k``.
``lockstep``
    the plant publishes sample ``k + 1`` as soon as the command of ``k``
    arrived, all topics reliable (writers keep last 1000);
    ``real_time_factor`` = steps x dt / wall time.

The environment matters: Fast DDS reads its profile from
``FASTRTPS_DEFAULT_PROFILES_FILE``, which importing ``flexarm_ros.nodes`` sets
(the suite's larger shared-memory segment and port queue). The role processes
never import ``flexarm_ros``; to compare like with like the caller passes the
environment the graph nodes get (``env=``; :mod:`bench_graph` passes its own
``os.environ``, which has the suite's profile). :func:`run_floor` then sets
``ROS_DOMAIN_ID`` (when ``domain_id`` is given) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` in it. Run from the command line,
the floor uses the caller's environment as is (no suite profile unless set, or
``--suite-profile``).

Usage::

    python bench/floor.py                          # every chain, both modes, 10 s
    python bench/floor.py --chain minimal --mode realtime --seconds 5
    python bench/floor.py --chain minimal --busy-core   # one core kept busy meanwhile
"""

import argparse
import itertools
import json
import math
import os
import queue
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time

__all__ = ['CHAINS', 'FloorError', 'MODES', 'calibrate_work', 'run_floor']

MODES = ('realtime', 'lockstep')
#: Topic -> (message type, JointState names, positions, velocities, efforts).
#: The type is ``JointState``, ``Float64``, ``UInt8`` or ``Clock``.
TOPICS = {
    'encoders': ('JointState', ('joint1', 'joint2'), 2, 0, 0),
    'tip_deflection': ('Float64', (), 0, 0, 0),
    'tip_deflection/stamped': ('JointState', ('tip',), 1, 0, 0),
    'sim/state': ('JointState', ('joint1', 'joint2', 'mode1', 'mode2'), 4, 4, 0),
    'sim/applied_torque': ('JointState', ('joint1', 'joint2'), 0, 0, 2),
    '/clock': ('Clock', (), 0, 0, 0),
    'estimated_encoders': ('JointState', ('joint1', 'joint2'), 2, 2, 0),
    'estimated_state': ('JointState', ('joint1', 'joint2', 'mode1', 'mode2'), 4, 4, 0),
    'torque_command': ('JointState', ('joint1', 'joint2'), 0, 0, 2),
    'reference': ('JointState', ('joint1', 'joint2'), 2, 2, 0),
    'monitor/epsilon': ('Float64', (), 0, 0, 0),
    'monitor/flag': ('UInt8', (), 0, 0, 0),
    'monitor/stamped': ('JointState', ('epsilon', 'flag'), 2, 0, 0),
}
_FULL = {
    'plant': {'pub': ('encoders', 'tip_deflection', 'tip_deflection/stamped', 'sim/state',
                      'sim/applied_torque', '/clock'),
              'sub': ('torque_command',), 'answer': 'torque_command'},
    'observer': {'pub': ('estimated_encoders', 'estimated_state'),
                 'sub': ('encoders', 'tip_deflection/stamped', 'torque_command', 'reference'),
                 'answer': 'encoders'},
    'controller': {'pub': ('torque_command', 'reference'), 'sub': ('estimated_encoders',),
                   'answer': 'estimated_encoders'},
    'monitor': {'pub': ('monitor/epsilon', 'monitor/flag', 'monitor/stamped'),
                'sub': ('encoders', 'estimated_encoders'), 'answer': 'estimated_encoders'},
}
#: Chain -> role -> published topics, subscribed topics, and the topic whose
#: sample ``k`` the role answers (with its publications stamped ``k``).
CHAINS = {
    'minimal': {
        'plant': {'pub': ('encoders',), 'sub': ('torque_command',), 'answer': 'torque_command'},
        'observer': {'pub': ('estimated_encoders',), 'sub': ('encoders',), 'answer': 'encoders'},
        'controller': {'pub': ('torque_command',), 'sub': ('estimated_encoders',),
                       'answer': 'estimated_encoders'},
    },
    'full': _FULL,
    'full+recorder': dict(_FULL, recorder={'pub': (), 'sub': tuple(TOPICS), 'answer': None}),
}
#: The CPU-bound process of ``busy=True``: ``while True: pass``, in blocks, until
#: its parent is gone (it outlives no crashed caller).
BUSY_LOOP = ('import os\nparent = os.getppid()\nwhile os.getppid() == parent:\n'
             '    for _ in range(1_000_000):\n        pass\n')
#: Depth of every writer in lockstep (reliable) and of the recorder's readers.
RELIABLE_DEPTH = 1000
#: Depth of the best-effort writers and of the chain's readers.
DEPTH = 10
#: Longest wait for the processes to match their endpoints [s].
CONNECT_TIMEOUT = 30.0
#: A role answers ``report`` once no message came for this long [s] (at most 5 s).
IDLE = 0.3
_TICK = os.sysconf('SC_CLK_TCK')
_STAMP = struct.Struct('<iI')
_counter = itertools.count()
_work_iters = {}
#: Iterations of the workload of an answering callback: 25 us on an idle core
#: of the 2-core development machine (about 78 ns per iteration, CPython 3.11).
WORK_ITERS = 320


class FloorError(RuntimeError):
    """A floor chain did not run: a process failed, did not connect or timed out."""


# ----------------------------------------------------------------------------
# The workload of a callback.

def _work(n):
    acc = 0.0
    for i in range(n):
        acc += i * 0.5
    return acc


def calibrate_work(work_us=25.0):
    """
    Count the iterations of the callback workload that take ``work_us`` of CPU here.

    The fastest of 60 timings of 2000 iterations (after 20 for warm-up) is
    scaled (the fastest, so that another process taking the CPU meanwhile
    does not inflate it); the result is kept for the process.

    Parameters
    ----------
    work_us : float
        CPU time of one callback's workload [us].

    Returns
    -------
    int
        Iterations of the workload loop, at least 1 (0 for ``work_us <= 0``).

    """
    if work_us <= 0:
        return 0
    if work_us not in _work_iters:
        n = 2000
        for _ in range(20):
            _work(n)
        best = min(_timed(n) for _ in range(60))
        _work_iters[work_us] = max(1, round(n * work_us * 1e-6 / best))
    return _work_iters[work_us]


def _timed(n):
    start = time.perf_counter()
    _work(n)
    return time.perf_counter() - start


# ----------------------------------------------------------------------------
# The role processes (rclpy imported here only: --help and the caller need none).

def _message_bytes(topic):
    """Serialize a template of the message of ``topic`` (a CDR little-endian bytearray)."""
    from rclpy.serialization import serialize_message
    kind, names, npos, nvel, neff = TOPICS[topic]
    if kind == 'JointState':
        from sensor_msgs.msg import JointState
        msg = JointState()
        msg.name = list(names)
        msg.position = [0.1 * (i + 1) for i in range(npos)]
        msg.velocity = [0.01 * (i + 1) for i in range(nvel)]
        msg.effort = [0.5 * (i + 1) for i in range(neff)]
    elif kind == 'Float64':
        from std_msgs.msg import Float64
        msg = Float64(data=0.25)
    elif kind == 'UInt8':
        from std_msgs.msg import UInt8
        msg = UInt8(data=2)
    else:
        from rosgraph_msgs.msg import Clock
        msg = Clock()
    return bytearray(serialize_message(msg))


def _message_class(topic):
    kind = TOPICS[topic][0]
    if kind == 'JointState':
        from sensor_msgs.msg import JointState
        return JointState
    if kind == 'Clock':
        from rosgraph_msgs.msg import Clock
        return Clock
    from std_msgs import msg
    return getattr(msg, kind)


def _stamped(topic):
    return TOPICS[topic][0] in ('JointState', 'Clock')


def _qos(mode, depth=None):
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    if mode == 'lockstep':
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth or RELIABLE_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth or DEPTH,
                      reliability=ReliabilityPolicy.BEST_EFFORT)


def _emit(**fields):
    sys.stdout.write(json.dumps(fields) + '\n')
    sys.stdout.flush()


class _Stdin:
    """Lines from the parent, read in a daemon thread."""

    def __init__(self):
        self.lines = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in sys.stdin:
            self.lines.put(line.strip())
        self.lines.put('eof')

    def get(self):
        try:
            return self.lines.get_nowait()
        except queue.Empty:
            return None


class _Role:
    """One process of a chain: its publishers, subscriptions and the answering callback."""

    def __init__(self, node, spec, chain, mode, rate, work_iters):
        self.node = node
        self.rate = rate
        self.work_iters = work_iters
        self.published = {}
        self.received = {}
        self.last_message = time.monotonic()
        self.answer_topic = spec['answer']
        self.kept = {}
        self.recorded = {}
        roles = CHAINS[chain]
        self.expect = []  # (entity, kind, count)
        self.pubs = {}
        self.templates = {}
        for topic in spec['pub']:
            pub = node.create_publisher(_message_class(topic), topic, _qos(mode))
            self.pubs[topic] = pub
            self.templates[topic] = _message_bytes(topic)
            self.published[topic] = 0
            readers = sum(topic in r['sub'] for r in roles.values())
            if readers:
                self.expect.append((pub, 'sub', readers))
        recorder = spec['answer'] is None
        for topic in spec['sub']:
            depth = RELIABLE_DEPTH if recorder else DEPTH
            if topic == spec['answer']:
                callback = self._answer
            elif recorder:
                callback = self._recorder(topic)
            else:
                callback = self._keeper(topic)
            sub = node.create_subscription(_message_class(topic), topic, callback,
                                           _qos(mode, depth), raw=True)
            self.received[topic] = 0
            writers = sum(topic in r['pub'] for r in roles.values())
            self.expect.append((sub, 'pub', writers))

    def connected(self):
        """Whether every endpoint matched as many peers as the chain has."""
        for entity, kind, count in self.expect:
            got = (entity.get_subscription_count() if kind == 'sub'
                   else entity.get_publisher_count())
            if got < count:
                return False
        return True

    def publish_all(self, k):
        """Publish every topic of the role with stamp ``k``."""
        sec, nsec = divmod(k, self.rate)
        nsec = nsec * (1_000_000_000 // self.rate)
        for topic, pub in self.pubs.items():
            buf = self.templates[topic]
            if _stamped(topic):
                _STAMP.pack_into(buf, 4, sec, nsec)
            pub.publish(bytes(buf))
            self.published[topic] += 1

    def stamp(self, data):
        """Sample index of serialized stamped bytes."""
        sec, nsec = _STAMP.unpack_from(data, 4)
        return sec * self.rate + round(nsec * self.rate / 1_000_000_000)

    def _answer(self, data):
        self.last_message = time.monotonic()
        self.received[self.answer_topic] += 1
        k = self.stamp(data)
        self.on_answer(k)

    def on_answer(self, k):
        _work(self.work_iters)
        self.publish_all(k)

    def _keeper(self, topic):
        def callback(data):
            self.last_message = time.monotonic()
            self.received[topic] += 1
            self.kept[topic] = data
        return callback

    def _recorder(self, topic):
        store = self.recorded.setdefault(topic, [])

        def callback(data):
            self.last_message = time.monotonic()
            self.received[topic] += 1
            store.append(data)
        return callback


class _Plant(_Role):
    """The plant: publishes sample ``k`` on its timer or when the command of ``k - 1`` came."""

    def __init__(self, node, spec, chain, mode, rate, work_iters, steps, warmup_steps):
        super().__init__(node, spec, chain, mode, rate, work_iters)
        self.mode = mode
        self.steps = steps
        self.warmup_steps = warmup_steps
        self.k = 0
        self.sent = [math.nan] * (steps + 1)
        self.got = [math.nan] * (steps + 1)
        self.duplicates = 0
        self.stale = 0
        self.timeouts = 0
        self.done = False
        self.timer = None
        self.t_measure = None

    def start(self):
        if self.mode == 'realtime':
            from rclpy.clock import Clock, ClockType
            self.timer = self.node.create_timer(1.0 / self.rate, self._tick,
                                                clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self._step()

    def _step(self):
        self.k += 1
        k = self.k
        if k == self.warmup_steps + 1:
            self.t_measure = time.monotonic()
            _emit(event='measure', k=k)
        _work(self.work_iters)
        self.sent[k] = time.monotonic()
        self.publish_all(k)
        if k == self.steps:
            if self.timer is not None:
                self.timer.cancel()
            if self.mode == 'realtime':
                self._end()

    def _end(self):
        self.done = True
        self.t_end = time.monotonic()
        _emit(event='end', k=self.k)

    def _tick(self):
        if self.k < self.steps:
            self._step()

    def on_answer(self, k):
        now = time.monotonic()
        if not 1 <= k <= self.steps or math.isnan(self.sent[k]):
            self.stale += 1
            return
        if not math.isnan(self.got[k]):
            self.duplicates += 1
            return
        self.got[k] = now
        if self.mode == 'lockstep' and k == self.k:
            if k == self.steps:
                self._end()
            else:
                self._step()

    def check_timeout(self, timeout=1.0):
        """Lockstep: publish sample ``k`` again when its command is ``timeout`` late."""
        if (self.mode == 'lockstep' and self.k and not self.done
                and math.isnan(self.got[self.k])
                and time.monotonic() - self.sent[self.k] > timeout):
            self.timeouts += 1
            self.sent[self.k] = time.monotonic()
            self.publish_all(self.k)

    def result(self):
        """Figures of the run (a JSON-able dict)."""
        import numpy as np
        sent = np.array(self.sent[1:])
        got = np.array(self.got[1:])
        dt = 1.0 / self.rate
        out = {'steps': self.k, 'rate_hz': self.rate, 'warmup_steps': self.warmup_steps,
               'duplicates': self.duplicates, 'stale': self.stale, 'timeouts': self.timeouts,
               'published': self.published}
        first = self.warmup_steps
        lat = got[first:] - sent[first:]
        n = lat.size
        arrived = lat[np.isfinite(lat)]
        missing = n - arrived.size
        late = int(np.count_nonzero(arrived > dt))
        out['steps_measured'] = int(n)
        out['late_pct'] = 100.0 * late / n if n else math.nan
        out['missing_pct'] = 100.0 * missing / n if n else math.nan
        out['late_or_missing_pct'] = 100.0 * (late + missing) / n if n else math.nan
        if arrived.size:
            out['latency_p50_ms'] = float(np.percentile(arrived, 50) * 1e3)
            out['latency_p99_ms'] = float(np.percentile(arrived, 99) * 1e3)
            out['latency_max_ms'] = float(arrived.max() * 1e3)
        wall_all = self.t_end - sent[0]
        out['wall_s'] = float(wall_all)
        if self.mode == 'lockstep':
            # first publish to the last command: steps x dt of simulated time
            out['real_time_factor'] = self.k * dt / wall_all if wall_all > 0 else math.nan
        else:
            span = sent[-1] - sent[0]
            out['real_time_factor'] = (self.k - 1) * dt / span if span > 0 else math.nan
            period = np.diff(sent[first:]) - dt
            if period.size:
                out['period_jitter_p99_ms'] = float(np.percentile(np.abs(period), 99) * 1e3)
        return out


def _role_main(args):
    """Body of one role process; prints JSON lines (events, result, report) on stdout."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental.events_executor import EventsExecutor
    spec = CHAINS[args.chain][args.role]
    rate = int(args.rate)
    stdin = _Stdin()
    rclpy.init()
    node = rclpy.create_node(f'floor_{args.role}', namespace=args.namespace,
                             start_parameter_services=False)
    executor = EventsExecutor()
    executor.add_node(node)
    if args.role == 'plant':
        role = _Plant(node, spec, args.chain, args.mode, rate, args.work_iters, args.steps,
                      args.warmup_steps)
    else:
        role = _Role(node, spec, args.chain, args.mode, rate, args.work_iters)
    code = 0
    try:
        ready = False
        started = False
        report_at = None
        drain_until = None
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1 if started or not ready else 0.01)
            line = stdin.get()
            if line == 'eof':
                _emit(event='stdin closed')
                code = 3
                break
            if not ready and role.connected():
                ready = True
                _emit(event='ready', role=args.role)
            if line == 'go' and args.role == 'plant':
                started = True
                role.start()
            if line == 'report':
                report_at = time.monotonic()
            if args.role == 'plant':
                if started:
                    role.check_timeout()
                if role.done and drain_until is None:
                    drain_until = time.monotonic() + 0.3
                if drain_until is not None and time.monotonic() > drain_until:
                    _emit(event='result', **role.result())
                    break
            elif report_at is not None:
                now = time.monotonic()
                if now - role.last_message > IDLE or now - report_at > 5.0:
                    stored = sum(len(v) for v in role.recorded.values())
                    _emit(event='report', role=args.role, received=role.received,
                          published=role.published, recorded=stored)
                    break
        else:
            _emit(event='context shut down')
            code = 4
    except (KeyboardInterrupt, ExternalShutdownException) as exc:
        _emit(event='interrupted', reason=type(exc).__name__)
        code = 130
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return code


# ----------------------------------------------------------------------------
# The caller's side.

def cpu_seconds(pid):
    """User + system CPU time of a process [s] (from ``/proc``), None if it is gone."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
            fields = stream.read().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _TICK


class _Process:
    """A child process whose stdout lines go to a shared queue as ``(name, line)``."""

    def __init__(self, name, argv, env, lines):
        self.name = name
        self.tail = []
        self.finished = False
        self.stderr = tempfile.TemporaryFile(mode='w+')
        self.proc = subprocess.Popen(argv, env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.stderr, text=True,
                                     bufsize=1)
        self.thread = threading.Thread(target=self._read, args=(lines,), daemon=True)
        self.thread.start()

    def _read(self, lines):
        for line in self.proc.stdout:
            self.tail = (self.tail + [line])[-3:]
            lines.put((self.name, line))
        lines.put((self.name, None))

    def send(self, text):
        try:
            self.proc.stdin.write(text + '\n')
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError, ValueError):
            pass

    def stderr_tail(self, chars=1500):
        try:
            self.stderr.seek(0)
            return self.stderr.read()[-chars:]
        except (OSError, ValueError):
            return ''

    def stop(self, timeout=3.0):
        """SIGINT, then SIGKILL after ``timeout``; close the pipes."""
        proc = self.proc
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGINT)
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        for stream in (proc.stdin, proc.stdout):
            try:
                stream.close()
            except (OSError, ValueError):
                pass
        self.stderr.close()


def _wait_for(lines, procs, want, timeout, on_line=None):
    """Read ``(name, line)`` from ``lines`` until ``want(events)`` holds; return the events."""
    deadline = time.monotonic() + timeout
    events = []
    while not want(events):
        left = deadline - time.monotonic()
        if left <= 0:
            raise FloorError(f'timed out after {timeout:.0f} s; got {len(events)} events')
        try:
            name, line = lines.get(timeout=min(left, 0.5))
        except queue.Empty:
            continue
        if line is None:
            proc = procs[name]
            code = proc.proc.wait()
            if not proc.finished and not want(events):
                last = [e['event'] for e in events if e['role'] == name][-3:]
                raise FloorError(f'{name} exited with {code} early (its last events: {last}, '
                                 f'last lines {proc.tail}):\n{proc.stderr_tail()}')
            continue
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if not isinstance(event, dict) or 'event' not in event:
            continue
        event['role'] = event.get('role', name)
        if event['event'] in ('result', 'report'):
            procs[name].finished = True  # its exit is no failure
        if on_line is not None:
            on_line(event)
        events.append(event)
    return events


def _environment(env, domain_id):
    env = dict(os.environ if env is None else env)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env


def run_floor(chain='minimal', mode='realtime', seconds=10.0, domain_id=None, env=None,
              busy=False, rate_hz=1000, warmup_s=1.0, steps=None, work_iters=WORK_ITERS,
              work_us=None,
              python=None, timeout=None):
    """
    Run one floor chain and return its figures.

    Parameters
    ----------
    chain : str
        A key of :data:`CHAINS`: ``minimal``, ``full`` or ``full+recorder``.
    mode : str
        ``realtime`` or ``lockstep``.
    seconds : float
        Simulated seconds (realtime: also wall seconds, the warm-up included).
    domain_id : int, optional
        ``ROS_DOMAIN_ID`` of the processes; default the one in ``env``.
    env : mapping, optional
        Environment of the processes; default ``os.environ``. Pass the one the
        graph nodes get (it holds the Fast DDS profile of the suite).
    busy : bool
        Keep one core busy with an unrelated CPU-bound process meanwhile.
    rate_hz : int
        Sample rate (1 / dt) [Hz]: the realtime timer, the stamps, the
        lateness threshold (one period) and lockstep's simulated time.
    warmup_s : float
        Realtime: seconds left out of the figures at the start. Lockstep: the
        CPU time per step is counted after the first tenth of the steps.
    steps : int, optional
        Number of samples; default ``seconds x rate_hz``.
    work_iters : int
        Iterations of the workload of each answering callback.
    work_us : float, optional
        Instead, calibrate the iterations to this CPU time [us] (see
        :func:`calibrate_work`).
    python : str, optional
        Interpreter of the processes; default ``sys.executable``.
    timeout : float, optional
        Longest wall time of the run [s]; default generous.

    Returns
    -------
    dict
        ``chain, mode, busy, steps, steps_measured, late_pct, missing_pct,
        late_or_missing_pct, latency_p50_ms, latency_p99_ms, latency_max_ms,
        real_time_factor, wall_s, timeouts, published`` (per topic, by the
        plant), ``cpu_s_per_step`` and ``cpu_ms_per_step`` (per process, from
        ``/proc``, over the measured steps), ``reports`` (what each other
        process received and published), ``work_iters``, ``work_us_fastest``; with a
        recorder also ``recorder_received``, ``recorder_expected`` and
        ``recorder_lost_pct``. The measured steps (``steps_measured``: the
        lateness, latency and CPU figures) are those after the warm-up in
        realtime, after the first tenth in lockstep (where the latency is the
        round trip and ``real_time_factor`` counts every step). In realtime
        ``real_time_factor`` is the rate the plant's timer kept.

    Raises
    ------
    ValueError
        For an unknown chain or mode, or fewer than 2 steps.
    FloorError
        When a process fails, the graph does not connect or the run times out.

    """
    if chain not in CHAINS:
        raise ValueError(f'chain: expected one of {", ".join(CHAINS)}, got {chain!r}')
    if mode not in MODES:
        raise ValueError(f'mode: expected one of {", ".join(MODES)}, got {mode!r}')
    rate = int(rate_hz)
    steps = int(round(seconds * rate)) if steps is None else int(steps)
    if steps < 2:
        raise ValueError(f'steps: expected at least 2, got {steps}')
    warmup = (min(int(round(warmup_s * rate)), steps - 1) if mode == 'realtime'
              else steps // 10)
    iters = calibrate_work(work_us) if work_us is not None else int(work_iters)
    work_fastest = min(_timed(iters) for _ in range(20)) * 1e6
    env = _environment(env, domain_id)
    python = python or sys.executable
    namespace = f'/floor_{os.getpid()}_{next(_counter)}'
    script = os.path.abspath(__file__)
    if timeout is None:
        timeout = CONNECT_TIMEOUT + 30.0 + (seconds if mode == 'realtime' else steps * 0.01)
    lines = queue.Queue()
    procs = {}
    busy_proc = None
    try:
        if busy:
            busy_proc = subprocess.Popen([python, '-c', BUSY_LOOP],
                                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL)
        for role in CHAINS[chain]:
            argv = [python, script, '--role', role, '--chain', chain, '--mode', mode,
                    '--namespace', namespace, '--rate', str(rate), '--steps', str(steps),
                    '--warmup-steps', str(warmup), '--work-iters', str(iters)]
            procs[role] = _Process(role, argv, env, lines)
        roles = set(procs)
        _wait_for(lines, procs, lambda ev: {e['role'] for e in ev
                                            if e['event'] == 'ready'} >= roles,
                  CONNECT_TIMEOUT)
        cpu = {}

        def snapshot(event):
            if event['event'] in ('measure', 'end'):
                cpu[event['event']] = (event['k'], {name: cpu_seconds(p.proc.pid)
                                                    for name, p in procs.items()})
        procs['plant'].send('go')
        events = _wait_for(lines, procs, lambda ev: any(e['event'] == 'result' for e in ev),
                           timeout, snapshot)
        result = next(e for e in events if e['event'] == 'result')
        others = [name for name in procs if name != 'plant']
        for name in others:
            procs[name].send('report')
        reports = _wait_for(lines, procs, lambda ev: {e['role'] for e in ev
                                                      if e['event'] == 'report'}
                            >= set(others), 15.0)
    finally:
        for proc in procs.values():
            proc.stop()
        if busy_proc is not None:
            busy_proc.kill()
            busy_proc.wait()
    result.pop('event', None)
    result.pop('role', None)
    out = {'chain': chain, 'mode': mode, 'busy': bool(busy), 'work_iters': iters,
           'work_us_fastest': work_fastest}
    out.update(result)
    out['reports'] = {r['role']: {'received': r['received'], 'published': r['published']}
                      for r in reports}
    out['cpu_s_per_step'] = {}
    if 'measure' in cpu and 'end' in cpu:
        (k0, first), (k1, last) = cpu['measure'], cpu['end']
        n = k1 - k0
        for name, value in first.items():
            if n > 0 and value is not None and last.get(name) is not None:
                out['cpu_s_per_step'][name] = (last[name] - value) / n
    out['cpu_ms_per_step'] = {k: round(v * 1e3, 4) for k, v in out['cpu_s_per_step'].items()}
    rec = next((r for r in reports if r['role'] == 'recorder'), None)
    if rec is not None:
        published = dict(result['published'])
        for r in reports:
            published.update(r['published'])
        expected = sum(published.values())
        received = sum(rec['received'].values())
        out['recorder_received'] = received
        out['recorder_expected'] = expected
        out['recorder_lost_pct'] = 100.0 * (expected - received) / expected if expected else 0.0
    return out


def summary_line(result):
    """One line of text with the main figures of a :func:`run_floor` result."""
    nan = math.nan
    label = result['chain'] + (', busy core' if result.get('busy') else '')
    text = f"  {label:<26} {result['mode']:<9} {result['steps']:6d} steps  "
    if result['mode'] == 'realtime':
        text += (f"late {result.get('late_pct', nan):6.2f} %  missing "
                 f"{result.get('missing_pct', nan):6.2f} %  latency p50 "
                 f"{result.get('latency_p50_ms', nan):6.3f} p99 "
                 f"{result.get('latency_p99_ms', nan):7.3f} ms  "
                 f"timer {result.get('real_time_factor', nan):.3f} x")
    else:
        text += (f"{result.get('real_time_factor', nan):6.3f} x real time  round trip p50 "
                 f"{result.get('latency_p50_ms', nan):6.3f} ms")
    cpu = result.get('cpu_ms_per_step') or {}
    if cpu:
        text += f'  CPU ms/step: total {sum(cpu.values()):.3f} (' + ' '.join(
            f'{k} {v:.3f}' for k, v in cpu.items()) + ')'
    if 'recorder_lost_pct' in result:
        text += f"  recorder lost {result['recorder_lost_pct']:.2f} %"
    return text


def main(argv=None):
    """Run floor chains (or, with ``--role``, one process of a chain)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--chain', nargs='+', choices=list(CHAINS), default=list(CHAINS),
                        help='chains to run (default: all)')
    parser.add_argument('--mode', nargs='+', choices=MODES, default=list(MODES),
                        help='modes to run (default: both)')
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='simulated seconds of each run (default: %(default)s)')
    parser.add_argument('--rate', type=int, default=1000, help='sample rate [Hz] (1 / dt)')
    parser.add_argument('--warmup', type=float, default=1.0,
                        help='realtime: seconds left out at the start (default: %(default)s)')
    parser.add_argument('--work-iters', type=int, default=WORK_ITERS,
                        help='iterations of the workload of each answering callback '
                             '(default: %(default)s, about 25 us)')
    parser.add_argument('--work-us', type=float,
                        help='calibrate the workload to this CPU time [us] instead')
    parser.add_argument('--busy-core', action='store_true',
                        help='keep one core busy with another process during each run')
    parser.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: inherited)')
    parser.add_argument('--suite-profile', action='store_true',
                        help="give the processes the Fast DDS profile of the suite's nodes "
                             '(flexarm_ros.nodes.common.use_dds_profile; this process imports '
                             'flexarm_ros for it, the role processes do not)')
    parser.add_argument('--rounds', type=int, default=1, help='repeat the runs alternately')
    parser.add_argument('--json', metavar='FILE', help='also write the results as JSON')
    # the role processes
    parser.add_argument('--role', help=argparse.SUPPRESS)
    parser.add_argument('--namespace', default='/floor', help=argparse.SUPPRESS)
    parser.add_argument('--steps', type=int, help=argparse.SUPPRESS)
    parser.add_argument('--warmup-steps', type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.role:
        args.chain = args.chain[0] if isinstance(args.chain, list) else args.chain
        args.mode = args.mode[0] if isinstance(args.mode, list) else args.mode
        return _role_main(args)
    env = dict(os.environ)
    if args.suite_profile:
        from flexarm_ros.nodes.common import use_dds_profile
        use_dds_profile(env)
    results = []
    iters = calibrate_work(args.work_us) if args.work_us is not None else args.work_iters
    print(f'floor: {os.cpu_count()} CPUs, ROS_DOMAIN_ID='
          f"{args.domain_id if args.domain_id is not None else os.environ.get('ROS_DOMAIN_ID')}"
          f', load average {os.getloadavg()[0]:.2f}, workload {iters} iterations '
          f'(fastest {min(_timed(iters) for _ in range(20)) * 1e6:.1f} us now), Fast DDS profile '
          f"{env.get('FASTRTPS_DEFAULT_PROFILES_FILE') or 'none'}", flush=True)
    for _ in range(args.rounds):
        for mode in args.mode:
            for chain in args.chain:
                try:
                    res = run_floor(chain, mode, args.seconds, domain_id=args.domain_id, env=env,
                                    busy=args.busy_core, rate_hz=args.rate,
                                    warmup_s=args.warmup, work_iters=iters)
                except FloorError as exc:
                    print(f'  {chain} {mode}: ERROR {exc}', flush=True)
                    continue
                results.append(res)
                print(summary_line(res), flush=True)
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(results, stream, indent=2)
            stream.write('\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
