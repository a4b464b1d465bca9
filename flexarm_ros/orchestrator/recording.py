"""
Recording: the ``recorder`` node's lifecycle in a run, and the check of its file.

With :attr:`RunOptions.record <flexarm_ros.orchestrator.options.RunOptions.record>`
the ``recorder`` node (:mod:`flexarm_ros.nodes.recorder`) records every topic
of the graph. A :class:`Recording` writes its parameter file (``use_sim_time``
and the scenario's YAML), starts it before the other nodes (a process, or a
node of the orchestrator's executor), and tells when it has a subscription
to every topic of the graph (:meth:`Recording.unrecorded_topics`): the plant
starts only then, so that step 0 is in the file. It is stopped after the
graph's processes, with SIGINT (:meth:`Recording.stop`), so that it takes what
is still in flight and closes the file with its summary;
:meth:`Recording.finish` reads the closed file's counts. A recorder that dies
does not stop the run: :attr:`Recording.facts` (``recording`` in the graph
facts) says what happened.
"""

import os
import shutil
import signal
import time

from rclpy.node import Node
import yaml

from flexarm_ros.contract.topics import Topics
from flexarm_ros.nodes.common import write_params_file
from flexarm_ros.orchestrator.graph import NICENESS, node_command, RECORDER
from flexarm_ros.orchestrator.processes import describe_exit, NodeProcess, stop_processes

__all__ = ['Recording', 'check_record_path']

#: Wall time the recorder gets after SIGINT to drain its queue and close the file [s].
_RECORDER_STOP = 30.0
#: In process, at the stop: the recorder takes messages until its count rests this long [s],
_RECORDER_REST = 0.2
#: ... or at most this long [s].
_RECORDER_CATCH_UP = 3.0
_POLL = 0.01


def check_record_path(path, overwrite=False, chunk_size=None):
    """
    Check that a recording can be written to ``path``; return its absolute path.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.mcap`` file.
    overwrite : bool
        An existing file may be replaced.
    chunk_size : int, optional
        The recorder's chunk size (the free space needed is a few chunks);
        default :data:`flexarm_ros.bag.DEFAULT_CHUNK_SIZE`.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        Naming ``--record`` and the reason: not a ``.mcap`` name, a directory,
        a missing or unwritable directory, an existing file (without
        ``overwrite``), not enough free space.

    """
    from flexarm_ros.bag.writer import DEFAULT_CHUNK_SIZE, MIN_FREE_CHUNKS
    text = os.fspath(path)
    full = os.path.abspath(os.path.expanduser(text)) if text else ''
    if os.path.splitext(full)[1].lower() != '.mcap':
        raise ValueError(f'--record: expected a .mcap file, got {text!r}')
    if os.path.isdir(full):
        raise ValueError(f'--record: {text!r} is a directory')
    parent = os.path.dirname(full)
    if not os.path.isdir(parent):
        raise ValueError(f'--record: directory {parent!r} does not exist')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f'--record: directory {parent!r} is not writable')
    if os.path.lexists(full):
        if not overwrite:
            raise ValueError(f'--record: {text!r} exists')
        if not os.path.isfile(full) or not os.access(full, os.W_OK):
            raise ValueError(f'--record: {text!r} exists and cannot be replaced')
    needed = MIN_FREE_CHUNKS * int(chunk_size or DEFAULT_CHUNK_SIZE)
    free = shutil.disk_usage(parent).free
    if free < needed:
        raise ValueError(f'--record: only {free} bytes free in {parent!r}, need at least '
                         f'{needed}')
    return full


class Recording:
    """
    The recorder of one run: its parameter file, its node or process, its facts.

    Parameters
    ----------
    scenario : flexarm_ros.core.scenario.Scenario
        The run (its YAML goes into the file's metadata).
    options : flexarm_ros.orchestrator.options.RunOptions
        ``record``, ``record_overwrite``, ``record_params``, ``mode``,
        ``python``, ``output``, ``start_timeout``, ``stop_timeout``.
    workdir : str
        Where the recorder's parameter file goes.
    namespace : str
        Normalized namespace of the graph.

    Attributes
    ----------
    path : str
        The ``.mcap`` file (absolute).
    recorder : NodeProcess or rclpy.node.Node or None
        The recorder, once started.
    facts : dict
        ``path``, ``messages``, ``topics``, ``complete``, ``error``.

    """

    def __init__(self, scenario, options, workdir, namespace):
        self.options = options
        self.namespace = namespace
        self.path = check_record_path(options.record, options.record_overwrite,
                                      options.record_params.get('chunk_size'))
        params = {'path': self.path, 'use_sim_time': True,
                  'overwrite': bool(options.record_overwrite),
                  'scenario': yaml.safe_dump(scenario.to_dict(), sort_keys=False)}
        params.update(options.record_params)
        self.params_file = write_params_file(
            os.path.join(workdir, 'recorder.yaml'), {RECORDER: params}, namespace)
        self.recorder = None
        self.facts = {'path': self.path, 'messages': None, 'topics': None,
                      'complete': False, 'error': None}
        self._died = None

    def start(self, spinner, env, note):
        """
        Start the recorder: a process, or a node of ``spinner``; a failure is reported.

        Parameters
        ----------
        spinner : flexarm_ros.orchestrator.spin.Spinner
            The orchestrator's executor (in process).
        env : dict
            The environment of a recorder process.
        note : callable
            Called with a line for the user.

        """
        opts = self.options
        if opts.mode == 'processes':
            self.recorder = NodeProcess(
                RECORDER, node_command(RECORDER, self.params_file, self.namespace, opts.python),
                env, opts.output, niceness=NICENESS[RECORDER]).start()
            note(f'started {RECORDER} (pid {self.recorder.pid}): {self.path}')
            return
        try:
            self.recorder = spinner.add_node(RECORDER, self.params_file, self.namespace)
        except Exception as exc:  # noqa: B902 - any failure: reported, the run goes on
            self.facts['error'] = f'recorder failed to start: {exc.__cause__ or exc}'
            note(self.facts['error'])

    def failed(self):
        """Return why the recorder stopped recording (its process died), or None."""
        rec = self.recorder
        if isinstance(rec, NodeProcess) and rec.died:
            rec.reap()
            tail = rec.tail(5)
            return f'recorder died ({describe_exit(rec.returncode)})' + \
                (f'\n--- last output of {RECORDER}:\n{tail}' if tail else '')
        return None

    def _is_recorder(self, info):
        return info.node_name == RECORDER and info.node_namespace == self.namespace

    def graph_topics(self, collector):
        """
        Return the topics of the graph the recorder must record, with their publishers.

        Those under the namespace, ``/clock`` and ``/diagnostics`` with a
        publisher other than the recorder, as the collector's graph view
        shows them.

        Returns
        -------
        dict
            ``{topic: list of publisher infos}``.

        """
        ns = self.namespace
        out = {}
        for name, _ in collector.get_topic_names_and_types():
            if not (name.startswith(ns + '/') or name in (Topics.CLOCK, Topics.DIAGNOSTICS)):
                continue
            publishers = collector.get_publishers_info_by_topic(name)
            if any(not self._is_recorder(i) for i in publishers):
                out[name] = publishers
        return out

    def unrecorded_topics(self, collector, graph=None):
        """
        Topics of the graph (:meth:`graph_topics`) the recorder has no subscription to (yet).

        In process, a subscription counts once it has matched every publisher.

        Parameters
        ----------
        collector : flexarm_ros.orchestrator.collection.Collector
            Whose graph view is asked.
        graph : dict, optional
            :meth:`graph_topics` of ``collector`` when already asked.

        Returns
        -------
        list of str

        """
        counts = self.recorder.subscription_counts() if isinstance(self.recorder, Node) \
            else None
        missing = []
        graph = self.graph_topics(collector) if graph is None else graph
        for name, publishers in graph.items():
            if counts is not None:
                if counts.get(name, 0) < len(publishers):
                    missing.append(name)
            elif not any(self._is_recorder(i)
                         for i in collector.get_subscriptions_info_by_topic(name)):
                missing.append(name)
        return missing

    def unmatched_topics(self, collector, graph=None):
        """
        Return what a recorder process still lacks in its matching: ``[]`` once all match.

        The graph view shows the recorder's subscriptions, not whether each
        has matched each writer yet (discovery between two other processes);
        the recorder's own status does (``topics``, ``unmatched``). It must
        count at least the topics of the graph the collector sees. In
        process, :meth:`unrecorded_topics` counts the matches already.
        ``graph`` is :meth:`graph_topics` of ``collector`` when already asked.

        Returns
        -------
        list of str
            Empty, or one line saying what the status lacks.

        """
        if isinstance(self.recorder, Node):
            return []
        status = collector.recorder_status
        try:
            topics, unmatched = int(status['topics']), int(status['unmatched'])
        except (KeyError, ValueError):
            return ['(no status of the recorder on its matching yet)']
        wanted = len(self.graph_topics(collector) if graph is None else graph)
        if topics < wanted or unmatched:
            return [f'({unmatched} of its {topics} topics not matched, {wanted} in the graph)']
        return []

    def wait_subscribed(self, collector, deadline, check, note):
        """
        Wait until the recorder subscribes to every topic of the graph, so that step 0 is in.

        Parameters
        ----------
        collector : flexarm_ros.orchestrator.collection.Collector
            Whose graph view is asked (:meth:`unrecorded_topics`).
        deadline : float
            ``time.monotonic()`` limit of the run; the wait takes at most
            ``start_timeout`` besides.
        check : callable
            Raises when the run failed (a node died).
        note : callable
            Called with a line for the user.

        Notes
        -----
        A recorder that dies or does not subscribe in time is reported in
        :attr:`facts`; the run goes on.

        """
        if self.recorder is None:
            return
        limit = min(deadline, time.monotonic() + self.options.start_timeout)
        while True:
            graph = self.graph_topics(collector)  # asked once a poll, for both checks
            missing = self.unrecorded_topics(collector, graph) or \
                self.unmatched_topics(collector, graph)
            if not missing:
                return
            failed = self.failed()
            if failed is None and time.monotonic() >= limit:
                failed = (f'the recorder did not subscribe to {", ".join(missing)} within '
                          f'{self.options.start_timeout:g} s')
            if failed is not None:
                self.facts['error'] = failed
                note(f'{failed}; the run goes on without a complete recording')
                return
            check()
            time.sleep(_POLL)

    def catch_up(self, spinning):
        """
        Before the graph's processes stop: note a death; in process, let it take its queues.

        Parameters
        ----------
        spinning : bool
            Whether the executor of an in-process recorder still spins; it is
            then given until its message count rests.

        """
        rec = self.recorder
        self._died = self.failed()
        if isinstance(rec, Node) and spinning:
            limit = time.monotonic() + _RECORDER_CATCH_UP
            last, rest = -1, time.monotonic()
            while time.monotonic() < limit:
                if rec.received != last:
                    last, rest = rec.received, time.monotonic()
                elif time.monotonic() - rest >= _RECORDER_REST:
                    break
                time.sleep(_POLL)

    def stop(self):
        """
        After the graph's processes: SIGINT to a recorder process, wait for its file, force.

        Nothing is in flight any more. The in-process recorder is destroyed
        with the other nodes.

        Returns
        -------
        int or None
            The exit code of the recorder process, None in process.

        """
        rec = self.recorder
        if not isinstance(rec, NodeProcess):
            return None
        rec.send(signal.SIGINT)
        if rec.wait(max(self.options.stop_timeout, _RECORDER_STOP)) is None:
            stop_processes([rec], self.options.stop_timeout)
        rec.join_output()
        if self._died and not self.facts['error']:
            self.facts['error'] = self._died
        elif rec.returncode != 0 and not self.facts['error']:
            self.facts['error'] = f'recorder exited with {describe_exit(rec.returncode)}'
        return rec.returncode

    def finish(self):
        """Read the message and topic counts of the closed file into :attr:`facts`."""
        from flexarm_ros.bag import BagError, open_bag
        facts = self.facts
        if isinstance(self.recorder, Node) and self.recorder.failure and not facts['error']:
            facts['error'] = self.recorder.failure
        try:
            with open_bag(self.path) as bag:
                facts['messages'], facts['topics'] = bag.message_count, len(bag.topics)
            facts['complete'] = True
        except BagError as exc:
            try:
                with open_bag(self.path, allow_truncated=True) as bag:
                    facts['messages'], facts['topics'] = bag.message_count, len(bag.topics)
            except BagError:
                pass
            if not facts['error']:
                facts['error'] = str(exc)
