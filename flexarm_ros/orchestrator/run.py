"""
The run itself: one scenario on the node graph, from the parameter files to the result.

:class:`GraphRun` composes the parts: the parameters of the nodes of
:data:`~flexarm_ros.orchestrator.graph.NODES`
(:func:`~flexarm_ros.orchestrator.graph.run_parameters`) written to one
parameter file, the orchestrator's executor and its
:class:`~flexarm_ros.orchestrator.collection.Collector`
(:class:`~flexarm_ros.orchestrator.spin.Spinner`), the nodes (each as its
own process, :class:`~flexarm_ros.orchestrator.processes.NodeProcess`, or
all on that executor), the recorder
(:class:`~flexarm_ros.orchestrator.recording.Recording`), the start gate
and the result. :func:`run_graph` runs it to its end, also when interrupted
(:func:`interrupt_on_signals`).

Start: the collector, then the recorder, then the nodes, the plant with
``autostart: false`` (it publishes ``/clock`` 0 and takes no step); once the
collector sees every node's publishers (and the graph their subscriptions),
the recorder subscribes to every topic and the loop nodes answer their
``~/connected`` with success (each of their links matched on their side),
the orchestrator calls the plant's ``~/start`` (:meth:`GraphRun.start_plant`),
again while the plant refuses because its own view of the loop is not
connected yet, so that no subscriber misses sample 0. The run ends when the
plant reports ``run complete`` on ``/diagnostics`` and the samples are in (or
all ``n_steps`` samples are in), when a node process dies, or after the
wall-clock timeout.
Shutdown sends SIGINT to the node processes one at a time, the last started
first, each once the one before has exited (:func:`stop_processes`: no two
DDS participants are torn down together); then SIGTERM and SIGKILL to any
still running; then the recorder is stopped.
"""

import os
import signal
import tempfile
import time

from std_srvs.srv import Trigger

from flexarm_ros.contract.diagnostics import connected_counts, START_COMPLETE
from flexarm_ros.nodes.common import write_params_file
from flexarm_ros.orchestrator.collection import Collector
from flexarm_ros.orchestrator.forked import start_forkserver
from flexarm_ros.orchestrator.graph import (
    graph_node_names, NICENESS, node_command, normalize_namespace, OrchestratorError,
    RECORDER, ros_environment, run_parameters)
from flexarm_ros.orchestrator.options import default_timeout, RunOptions, RunResult
from flexarm_ros.orchestrator.processes import (
    describe_exit, NodeProcess, stop_processes, write_prefixed)
from flexarm_ros.orchestrator.recording import Recording
from flexarm_ros.orchestrator.spin import Spinner

__all__ = ['ANSWER_WAIT', 'call_until_success', 'GraphRun', 'Interrupted', 'interrupt_on_signals',
           'run_graph']

#: Wall time to wait for the last samples once the plant reports completion [s].
_GRACE = 3.0
_POLL = 0.01
#: Wall time between two ``~/start`` (or ``~/connected``) calls refused [s].
_START_RETRY = 0.1
#: Wall time a ``~/start`` or ``~/connected`` request waits for its answer
#: before it is sent again [s] (:func:`call_until_success`).
ANSWER_WAIT = 2.0


def _refused(response):
    """Why a ``Trigger`` response refuses (its message), or None when it succeeds."""
    return None if response.success else response.message


def _poll(condition, limit, check):
    """Wait until ``condition()``, calling ``check()`` meanwhile; False once ``limit`` passed."""
    while not condition():
        check()
        if time.monotonic() >= limit:
            return False
        time.sleep(_POLL)
    return True


def _timed_out(since, what):
    return OrchestratorError(f'timed out after {time.monotonic() - since:.1f} s waiting for '
                             f'{what}')


def _start_refusal(response):
    """
    Why the plant's ``~/start`` answer refuses, or None.

    :data:`~flexarm_ros.contract.diagnostics.START_COMPLETE` (``refused: the run
    is complete ...``) is accepted: the graph's plant waits for
    ``~/start`` (``autostart: false``), so a complete run was started by an
    earlier request of ours whose answer was lost (:func:`call_until_success`
    sends it again), and the run ended within the answer's wait.
    """
    if not response.success and response.message.startswith(START_COMPLETE):
        return None
    return _refused(response)


def call_until_success(client, deadline, node, refusal=_refused, check=None, note=None,
                       since=None, answer_wait=None):
    """
    Call the ``Trigger`` service of ``client`` until it succeeds; return its message.

    A request not answered within ``answer_wait`` seconds is withdrawn and
    sent again: a service may drop its answer (rmw_fastrtps sends none when
    the client's response reader has not matched on its side within 100 ms
    of the request; ``service_is_ready`` sees only the request's side). The
    calls are queries or idempotent (the plant answers a second ``~/start``
    with ``already running``, or that its run is complete).

    Parameters
    ----------
    client : rclpy.client.Client
        Of ``std_srvs/Trigger``, on a spinning executor.
    deadline : float
        ``time.monotonic()`` limit.
    node : str
        The serving node's name, for the messages.
    refusal : callable
        ``refusal(response)`` says why a response is not accepted, None when
        it is (default: its message unless it succeeds). A refused call is
        repeated every :data:`_START_RETRY` s.
    check : callable, optional
        Called while waiting; raises to give up (a node died).
    note : callable, optional
        ``note(text)`` for a request sent again.
    since : float, optional
        ``time.monotonic()`` the ``timed out after`` messages count from.
    answer_wait : float, optional
        Default :data:`ANSWER_WAIT`.

    Raises
    ------
    OrchestratorError
        ``timed out ...`` with the last answer (``no answer`` for none), or
        the service failed.

    """
    check = check or (lambda: True)
    since = time.monotonic() if since is None else since
    answer_wait = ANSWER_WAIT if answer_wait is None else answer_wait
    name = client.srv_name
    if not _poll(client.service_is_ready, deadline, check):
        raise _timed_out(since, f'the {node} service {name}')
    answer = 'no answer'
    while True:
        future = client.call_async(Trigger.Request())
        if not _poll(future.done, min(deadline, time.monotonic() + answer_wait), check):
            client.remove_pending_request(future)
            if time.monotonic() >= deadline:
                raise _timed_out(since, f'the {node} to answer {name} (last answer: {answer})')
            if note is not None:
                note(f'no answer from the {node} to {name} within {answer_wait:g} s: '
                     'asking again')
            continue
        response = future.result()
        if response is None:
            raise OrchestratorError(f'{name} failed: {future.exception()}')
        answer = refusal(response)
        if answer is None:
            return response.message
        if time.monotonic() >= deadline:
            raise _timed_out(since, f'the {node} to accept {name} (last answer: {answer})')
        check()
        time.sleep(_START_RETRY)


class GraphRun:
    """
    One run of a scenario on the node graph (processes or in-process), with its collector.

    Use as a context manager, or :meth:`start`, :meth:`wait`, :meth:`stop` and
    :meth:`result`; :func:`run_graph` does all of it.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
    options : RunOptions, optional
    workdir : str, optional
        Where the parameter files go; default a temporary directory removed by :meth:`stop`.

    Attributes
    ----------
    names : list of str
        The graph's nodes, in start order.
    processes : dict
        ``{name: NodeProcess}`` (processes mode).
    nodes : dict
        ``{name: node}`` (in process).
    collector : Collector
        Once started.
    recording : Recording or None
        With :attr:`RunOptions.record`.
    status, error : str or None
        After :meth:`wait`: ``'ok'``, ``'timeout'``, ``'failed'`` (or
        ``'interrupted'``, set by :func:`run_graph`) and what went wrong.

    """

    def __init__(self, scenario, options=None, workdir=None):
        self.scenario = scenario
        self.options = opts = options or RunOptions()
        opts.check()
        self.namespace = normalize_namespace(opts.namespace)
        self.per_node = run_parameters(scenario, opts.clock_mode, opts.integrator,
                                       opts.start_timeout, opts.node_params, opts.markers)
        self.names = graph_node_names(self.per_node)
        self._tmp = None
        if workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix='flexarm-run-')
            workdir = self._tmp.name
        self.workdir = workdir
        self.params_file = write_params_file(
            os.path.join(workdir, 'params.yaml'),
            {name: self.per_node.get(name, {}) for name in self.names}, self.namespace)
        self.env = ros_environment(opts.domain_id)
        self.recording = (Recording(scenario, opts, workdir, self.namespace)
                          if opts.record is not None else None)
        self.processes = {}
        self.nodes = {}
        self.spinner = None
        self.collector = None
        self.status = None
        self.error = None
        self.signum = None
        self.died = []
        self.exit_codes = {}
        self.stop_facts = {}
        self.start_wall = None
        self.plant_start_wall = None
        self.end_wall = None
        self.deadline = None
        self._stopped = False

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    # ------------------------------------------------------------------ start

    def start(self):
        """
        Start the collector, the recorder and the nodes, then the plant's stepping.

        Returns once the plant steps.

        Raises
        ------
        OrchestratorError
            When a node dies or the graph does not come up within ``start_timeout``.

        """
        opts = self.options
        self.start_wall = time.monotonic()
        timeout = opts.timeout if opts.timeout is not None else \
            default_timeout(self.scenario, opts.clock_mode)
        self.deadline = self.start_wall + timeout
        if opts.mode == 'processes' and opts.python is None:
            start_forkserver()  # its preload beside the collector's setup
        self.spinner = Spinner(opts, self.env)
        self.collector = self.spinner.add(Collector(
            self.scenario, self.namespace, self.spinner.context, collect=opts.collect))
        self.spinner.start(self.collector)
        if self.recording is not None:
            self.recording.start(self.spinner, self.env, self._note)
        for name in self.names:  # the plant takes no step before start_plant()
            self._start_node(name)
        self._wait(self.collector.ready, self._start_limit(),
                   f'the nodes {", ".join(self.names)} to come up')
        if self.recording is not None:
            self.recording.wait_subscribed(self.collector, self.deadline, self.check, self._note)
        # every node-to-node link matched on both sides: a sample sent before its reader
        # matched is lost (the observer once missed the command of sample 0 after a fixed
        # 0.5 s wait here, and stepped with held inputs)
        for name, client in self.collector.connected_clients.items():
            if name in self.names:
                self._wait_connected(client, name)
        self.plant_start_wall = time.monotonic()
        self.start_plant(self._start_limit())
        return self

    def _start_limit(self):
        return min(self.deadline, time.monotonic() + self.options.start_timeout)

    def _start_node(self, name):
        """Start the node ``name``: its process (again), or a node of the executor."""
        opts = self.options
        if opts.mode == 'in-process':
            node = self.spinner.add_node(name, self.params_file, self.namespace)
            self.nodes[name] = node
            return node
        proc = self.processes.get(name)
        if proc is None:
            proc = NodeProcess(name, node_command(name, self.params_file, self.namespace,
                                                  opts.python), self.env, opts.output,
                               niceness=NICENESS.get(name, 0))
            self.processes[name] = proc
        proc.start()
        self._note(f'started {name} (pid {proc.pid})')
        return proc

    def start_plant(self, deadline):
        """
        Call the plant's ``~/start`` until it steps (it publishes sample 0, then answers).

        The plant refuses while its own view of the loop is not connected (an
        endpoint it knows of is not matched yet): the call is repeated every
        :data:`_START_RETRY` seconds.

        Parameters
        ----------
        deadline : float
            ``time.monotonic()`` limit.

        Returns
        -------
        str
            The plant's answer (``started ...`` or ``already running ...``; ``refused:
            the run is complete ...`` after a lost answer, :func:`_start_refusal`).

        Raises
        ------
        OrchestratorError
            ``timed out ...`` with the plant's last refusal, or a node died.

        """
        answer = self._call_until_success(self.collector.start_client, deadline, 'plant',
                                          _start_refusal)
        self._note(f'plant: {answer}')
        return answer

    def _wait_connected(self, client, node):
        """
        Call ``node``'s ``~/connected`` until it succeeds and its publishers match what we see.

        Its inputs are matched on its side; each of its publishers must also
        have matched as many subscriptions as the collector's graph knows of
        on that topic (the publishing node may not have discovered them yet).
        """
        def refusal(response):
            if not response.success:
                return response.message
            short = []
            for topic, count in connected_counts(response.message).items():
                known = self.collector.count_subscribers(topic)
                if count < known:
                    short.append(f'{topic}: {count} of {known} subscriptions matched')
            return '; '.join(short) or None
        self._call_until_success(client, self._start_limit(), node, refusal)

    def _call_until_success(self, client, deadline, node, refusal=_refused):
        """Call ``node``'s ``Trigger`` service until it succeeds (:func:`call_until_success`)."""
        return call_until_success(client, deadline, node, refusal, check=self.check,
                                  note=self._note, since=self.start_wall)

    def unrecorded_topics(self):
        """Return the graph's topics the recorder has no subscription to (:class:`Recording`)."""
        return self.recording.unrecorded_topics(self.collector)

    def _note(self, text):
        write_prefixed(self.options.output, 'flexarm-run', text)

    def _wait(self, condition, deadline, what):
        if not _poll(condition, deadline, self.check):
            raise _timed_out(self.start_wall, what)

    def check(self):
        """Raise :class:`OrchestratorError` if a node process died or a callback raised."""
        errors = self.spinner.errors if self.spinner is not None else ()
        if errors:
            exc = errors[0]
            raise OrchestratorError(f'a callback raised {type(exc).__name__}: {exc}') from exc
        dead = [p for p in self.processes.values() if p.died]
        if dead:
            for proc in dead:
                proc.reap()
                self.died.append((proc.name, proc.returncode))
            text = '; '.join(f'node {p.name} died ({describe_exit(p.returncode)})'
                             for p in dead)
            tails = ''.join(f'\n--- last output of {p.name}:\n' + p.tail(10)
                            for p in dead if p.lines)
            raise OrchestratorError(text + tails)
        return True

    # ------------------------------------------------------------------ process control

    def kill(self, name, sig=signal.SIGKILL):
        """Kill a node process (a failure injected on purpose: not reported as a death)."""
        return self.processes[name].kill(sig)

    def restart(self, name):
        """Start a node process again (after :meth:`kill` or an exit)."""
        proc = self.processes[name]
        if proc.running:
            raise OrchestratorError(f'{name}: still running')
        return proc.start()

    # ------------------------------------------------------------------ run and stop

    def finished(self):
        """Whether the run is over: the plant completed and the samples are in."""
        col = self.collector
        if col.failure is not None:
            return True
        if col.all_in():
            return True
        if col.completions == 0:
            return False
        if not col.collect:
            return True
        return time.monotonic() - col.complete_wall >= _GRACE

    def wait(self, condition=None):
        """
        Wait for the end of the run (or ``condition()``), a death or the deadline.

        Returns the status (``'ok'``, ``'timeout'``, ``'failed'``) and sets
        :attr:`status` and :attr:`error`; a KeyboardInterrupt propagates.

        """
        condition = condition or self.finished
        try:
            self._wait(condition, self.deadline, 'the run to complete')
        except OrchestratorError as exc:
            self.status = 'timeout' if str(exc).startswith('timed out') else 'failed'
            self.error = str(exc)
            return self.status
        self.end_wall = time.monotonic()
        if self.collector.failure is not None:
            self.status, self.error = 'failed', self.collector.failure
        else:
            self.status = 'ok'
        return self.status

    def stop(self):
        """
        Stop the nodes (SIGINT one by one, SIGTERM, SIGKILL), recorder, executor; idempotent.

        Returns
        -------
        dict
            ``{node: exit code}`` of the processes.

        """
        if self._stopped:
            return self.exit_codes
        self._stopped = True
        if self.end_wall is None:
            self.end_wall = time.monotonic()
        rec = self.recording
        if rec is not None:
            rec.catch_up(self.spinner is not None and self.spinner.spinning)
        if self.processes:
            codes = stop_processes(reversed(list(self.processes.values())),
                                   self.options.stop_timeout)
            phases, seconds = codes.pop('_phase'), codes.pop('_seconds')
            self.stop_facts = {name: {'ended_by': ended_by, 'seconds': seconds.get(name)}
                               for name, ended_by in phases.items()}
            self.exit_codes = codes
        if rec is not None:
            code = rec.stop()  # nothing is in flight any more
            if code is not None:
                self.exit_codes[RECORDER] = code
        if self.spinner is not None:
            self.spinner.close()
        if rec is not None:
            rec.finish()
        if self._tmp is not None:
            self._tmp.cleanup()
        return self.exit_codes

    # ------------------------------------------------------------------ result

    def graph_facts(self):
        """Mode, executor, nodes, timings, timeouts and missing samples, for the summary."""
        opts = self.options
        facts = {
            'mode': opts.mode, 'executor': opts.executor, 'clock_mode': opts.clock_mode,
            'namespace': self.namespace, 'domain_id': self.env.get('ROS_DOMAIN_ID'),
            'nodes': list(self.names),
            'injector': 'injector' in self.names,
        }
        if self.recording is not None:
            facts['recording'] = dict(self.recording.facts)
        if self.stop_facts:
            facts['stop'] = dict(self.stop_facts)
        if self.collector is None:
            return facts
        facts.update(self.collector.facts())
        if self.start_wall is not None and self.end_wall is not None:
            facts['wall_time'] = round(self.end_wall - self.start_wall, 3)
        return facts

    def result(self):
        """Return the :class:`RunResult` (after :meth:`wait`; :meth:`stop` may come before)."""
        col = self.collector
        collected = col is not None and col.collect
        series, events = {}, None
        if collected:
            try:
                col.drain()
            except Exception:  # noqa: B902 - the context may be gone after the stop
                pass
            series = col.series(col.n if self.status == 'ok' else col.samples_done())
            events = col.run_events()
        graph = self.graph_facts()
        if collected:
            graph['unfiled_monitor_messages'] = col.unfiled
        return RunResult(status=self.status or 'failed', error=self.error, series=series,
                         died=list(self.died), exit_codes=dict(self.exit_codes),
                         plant_status=dict(col.plant_status) if col is not None else {},
                         graph=graph, signum=self.signum, events=events)


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived (raised in the main thread by :func:`interrupt_on_signals`)."""

    def __init__(self, signum):
        super().__init__(f'interrupted by {signal.Signals(signum).name}')
        self.signum = signum


def interrupt_on_signals():
    """
    Make the first SIGINT or SIGTERM raise :class:`Interrupted`, and ignore later ones.

    The shutdown that follows the first signal is then not cut short. Call
    from the main thread; returns the previous handlers.
    """
    seen = []

    def handler(signum, frame):
        if not seen:
            seen.append(signum)
            raise Interrupted(signum)
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    return previous


def run_graph(scenario, options=None):
    """
    Run ``scenario`` on the node graph and collect its series.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
        The run.
    options : RunOptions, optional
        How to run it; default :class:`RunOptions()`.

    Returns
    -------
    RunResult
        ``status`` ``'interrupted'`` after :class:`Interrupted` or
        KeyboardInterrupt (the graph is shut down first).

    """
    run = GraphRun(scenario, options)
    try:
        try:
            run.start()
        except OrchestratorError as exc:
            run.status = 'timeout' if str(exc).startswith('timed out') else 'failed'
            run.error = str(exc)
        else:
            run.wait()
    except (Interrupted, KeyboardInterrupt) as exc:
        run.status = 'interrupted'
        run.error = str(exc) or 'interrupted'
        run.signum = getattr(exc, 'signum', signal.SIGINT)
    finally:
        run.stop()
    return run.result()
