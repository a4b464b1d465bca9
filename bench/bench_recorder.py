"""
Benchmark of the ``recorder`` node: CPU per recorded message, old design against new.

A publisher process publishes the graph's per-step message mix (13 topics:
``/clock``, the sensor streams, the estimates, the commands and the
monitor's outputs, with the suite's QoS and JointState payloads of the
graph's sizes, serialized and published as raw bytes) at ``--rate`` steps a
wall second for ``--seconds``; the recorder runs in its own process
(``python -m flexarm_ros.nodes.recorder --ros-args -r __ns:=/flexarm -p
use_sim_time:=true``), once from another checkout (``--baseline DIR``; by
default ``git archive main`` into a temporary directory: the design whose
callbacks the executor dispatches per message) and once from this tree,
alternately, ``--rounds`` times, so that a change of machine load hits both
alike. For each run it prints the recorder process's CPU seconds (user +
system, from ``/proc/PID/stat``) from the first step until a second after
the last, per recorded message, and the messages lost: per topic, the file
must hold every step's message, in order (each payload carries its step).
The recorder's idle CPU (a second before the first step, subscribed) is
printed too.

Usage::

    python bench/bench_recorder.py [--seconds 5] [--rounds 2] [--rate 1000]
    python bench/bench_recorder.py --baseline /tmp/rec-baseline --json out.json

Run it with ``ROS_DOMAIN_ID`` set to a domain of your own; on a shared
2-core machine the figures move with whatever else runs (the load average is
printed with them).
"""

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NAMESPACE = '/flexarm'
#: (topic, kind, QoS name, JointState field sizes) of one step, as the graph publishes.
MIX = (
    ('/clock', 'clock', 'CLOCK_QOS', None),
    ('encoders', 'joint', 'SENSOR_QOS', {'position': 2}),
    ('tip_deflection', 'float', 'SENSOR_QOS', None),
    ('tip_deflection/stamped', 'joint', 'SENSOR_QOS', {'position': 1}),
    ('sim/state', 'joint', 'SENSOR_QOS', {'position': 4, 'velocity': 4}),
    ('estimated_state', 'joint', 'SENSOR_QOS', {'position': 4, 'velocity': 4}),
    ('estimated_encoders', 'joint', 'SENSOR_QOS', {'position': 2}),
    ('reference', 'joint', 'COMMAND_PUB_QOS', {'position': 2, 'velocity': 2}),
    ('torque_command', 'joint', 'COMMAND_PUB_QOS', {'position': 2, 'effort': 2}),
    ('sim/applied_torque', 'joint', 'COMMAND_PUB_QOS', {'position': 2, 'effort': 2}),
    ('monitor/epsilon', 'float', 'COMMAND_PUB_QOS', None),
    ('monitor/flag', 'uint8', 'COMMAND_PUB_QOS', None),
    ('monitor/stamped', 'joint', 'COMMAND_PUB_QOS', {'position': 2}),
)


def _full(topic):
    return topic if topic.startswith('/') else f'{NAMESPACE}/{topic}'


# ----------------------------------------------------------------------------
# The publisher process.

def publish(seconds, rate):
    """Publish the mix at ``rate`` steps per wall second (the ``--publish`` process)."""
    import rclpy
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, UInt8

    from flexarm_ros.nodes import common

    rclpy.init()
    node = rclpy.create_node('bench_publisher', namespace=NAMESPACE)
    pubs = []
    for topic, kind, qos, sizes in MIX:
        cls = {'clock': Clock, 'joint': JointState, 'float': Float64, 'uint8': UInt8}[kind]
        pubs.append((node.create_publisher(cls, topic, getattr(common, qos)), kind, sizes))
    deadline = time.monotonic() + 120.0
    while any(p.get_subscription_count() < 1 for p, _, _ in pubs):
        if time.monotonic() > deadline:
            print('timeout waiting for the recorder', flush=True)
            return 1
        time.sleep(0.05)
    print('ready', flush=True)
    time.sleep(1.0)  # the recorder's idle CPU is measured meanwhile
    dt = 1.0 / rate
    steps = int(round(seconds * rate))
    joint = JointState()
    clock = Clock()
    print('start', flush=True)
    t0 = time.monotonic()
    late = 0
    for k in range(steps):
        target = t0 + k * dt
        wait = target - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        elif wait < -dt:
            late += 1
        ns = int(round(k * dt * 1e9))
        sec, nsec = divmod(ns, 1_000_000_000)
        for pub, kind, sizes in pubs:
            if kind == 'clock':
                clock.clock.sec, clock.clock.nanosec = sec, nsec
                data = serialize_message(clock)
            elif kind == 'joint':
                joint.header.stamp.sec, joint.header.stamp.nanosec = sec, nsec
                for field, size in sizes.items():
                    setattr(joint, field, [float(k)] * size)
                data = serialize_message(joint)
                joint.position = joint.velocity = joint.effort = []
            elif kind == 'float':
                data = serialize_message(Float64(data=float(k)))
            else:
                data = serialize_message(UInt8(data=k % 256))
            pub.publish(data)
    wall = time.monotonic() - t0
    print(f'done {steps} {late} {wall:.3f}', flush=True)
    time.sleep(0.5)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ----------------------------------------------------------------------------
# The measurement.

def cpu_seconds(pid):
    """User + system CPU seconds of process ``pid`` (``/proc/PID/stat``)."""
    with open(f'/proc/{pid}/stat') as stat:
        fields = stat.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _step_of(bag, msg, kind):
    value = bag.decode(msg)
    if kind == 'clock':
        return value.clock.sec * 1_000_000_000 + value.clock.nanosec
    if kind == 'joint':
        return int(value.position[0])
    return int(value.data)


def check_file(path, steps, rate):
    """Per topic: messages in the file, lost, and whether they are in step order."""
    from flexarm_ros.bag import open_bag
    out = {}
    with open_bag(path) as bag:
        for topic, kind, _, _ in MIX:
            name = _full(topic)
            got = [_step_of(bag, m, kind) for m in bag.messages(topics=[name])]
            if kind == 'clock':
                got = [int(round(v * rate / 1e9)) for v in got]
            if kind == 'uint8':
                expected = [k % 256 for k in range(steps)]
                in_order = all(b == (a + 1) % 256 for a, b in zip(got, got[1:]))
            else:
                expected = list(range(steps))
                in_order = all(b > a for a, b in zip(got, got[1:]))
            out[name] = {'messages': len(got), 'lost': steps - len(got),
                         'in_order': in_order, 'complete': got == expected}
    return out


def run_recorder(label, pythonpath, seconds, rate, workdir):
    """One run: the publisher and the recorder of ``pythonpath``; returns the figures."""
    env = dict(os.environ)
    env['PYTHONPATH'] = pythonpath + os.pathsep + env.get('PYTHONPATH', '')
    path = os.path.join(workdir, f'{label}_{time.monotonic_ns()}.mcap')
    rec = subprocess.Popen(
        [sys.executable, '-m', 'flexarm_ros.nodes.recorder', '--ros-args',
         '-r', f'__ns:={NAMESPACE}', '-p', f'path:={path}', '-p', 'use_sim_time:=true'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        cwd=workdir)
    pub_env = dict(os.environ)
    pub_env['PYTHONPATH'] = REPO + os.pathsep + pub_env.get('PYTHONPATH', '')
    pub = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), '--publish', '--seconds', str(seconds),
         '--rate', str(rate)], env=pub_env, stdout=subprocess.PIPE, text=True)
    row = {'design': label}
    try:
        for line in pub.stdout:
            word = line.split()[0] if line.split() else ''
            if word == 'ready':
                idle0 = cpu_seconds(rec.pid), time.monotonic()
            elif word == 'start':
                start = cpu_seconds(rec.pid), time.monotonic()
                row['idle_cpu_per_s'] = (start[0] - idle0[0]) / (start[1] - idle0[1])
            elif word == 'done':
                _, steps, late, wall = line.split()
                row.update(steps=int(steps), late_steps=int(late), wall=float(wall))
                break
            elif word == 'timeout':
                raise RuntimeError('the recorder did not subscribe')
        time.sleep(1.0)
        end = cpu_seconds(rec.pid), time.monotonic()
        pub.wait(30)
        rec.send_signal(signal.SIGINT)
        out, _ = rec.communicate(timeout=120)
        if rec.returncode != 0:
            raise RuntimeError(f'recorder exited with {rec.returncode}:\n{out}')
    finally:
        for proc in (pub, rec):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    topics = check_file(path, row['steps'], rate)
    recorded = sum(t['messages'] for t in topics.values())
    row.update(
        cpu=end[0] - start[0], messages=recorded,
        published=row['steps'] * len(MIX), lost=sum(t['lost'] for t in topics.values()),
        complete=all(t['complete'] for t in topics.values()),
        in_order=all(t['in_order'] for t in topics.values()),
        lost_by_topic={k: t['lost'] for k, t in topics.items() if t['lost']})
    row['cpu_us_per_message'] = row['cpu'] / max(recorded, 1) * 1e6
    os.unlink(path)
    return row


def _baseline_tree(ref, workdir):
    tree = os.path.join(workdir, 'rec-baseline')
    os.makedirs(tree)
    archive = subprocess.run(['git', '-C', REPO, 'archive', ref], check=True,
                             capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', tree], input=archive, check=True)
    return tree


def main(argv=None):
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=5.0,
                        help='wall seconds of publishing per run (default: %(default)s)')
    parser.add_argument('--rate', type=float, default=1000.0,
                        help='steps per wall second (default: %(default)s)')
    parser.add_argument('--rounds', type=int, default=2,
                        help='old/new pairs, run alternately (default: %(default)s)')
    parser.add_argument('--baseline', help='checkout of the old recorder (default: '
                        'git archive of --baseline-ref into a temporary directory)')
    parser.add_argument('--baseline-ref', default='main',
                        help='git ref of the old recorder (default: %(default)s)')
    parser.add_argument('--json', help='also write the rows to this file')
    parser.add_argument('--publish', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.publish:
        return publish(args.seconds, args.rate)
    workdir = tempfile.mkdtemp(prefix='bench-recorder-')
    rows = []
    try:
        baseline = args.baseline or _baseline_tree(args.baseline_ref, workdir)
        print(f'{len(MIX)} topics x {args.rate:g} Hz for {args.seconds:g} s; '
              f'old = {baseline}, new = {REPO}; load average '
              f'{" ".join(f"{v:.2f}" for v in os.getloadavg())}', flush=True)
        for _ in range(args.rounds):
            for label, tree in (('old', baseline), ('new', REPO)):
                row = run_recorder(label, tree, args.seconds, args.rate, workdir)
                rows.append(row)
                print(f"  {label}: {row['cpu_us_per_message']:6.1f} us CPU per message "
                      f"({row['cpu']:.2f} s for {row['messages']} of {row['published']}; "
                      f"idle {row['idle_cpu_per_s'] * 100:.1f} % of a core), "
                      f"lost {row['lost']} {row['lost_by_topic'] or ''}, "
                      f"complete {row['complete']}, in order {row['in_order']}, "
                      f"publisher {row['steps'] / row['wall']:.0f} steps/s", flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    summary = {}
    for label in ('old', 'new'):
        summary[label] = statistics.median(
            r['cpu_us_per_message'] for r in rows if r['design'] == label)
    print(f"median CPU per recorded message: old {summary['old']:.1f} us, new "
          f"{summary['new']:.1f} us, old / new = {summary['old'] / summary['new']:.2f}; "
          f'load average {" ".join(f"{v:.2f}" for v in os.getloadavg())}')
    if args.json:
        with open(args.json, 'w') as out:
            json.dump({'rows': rows, 'median_us': summary}, out, indent=1)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
