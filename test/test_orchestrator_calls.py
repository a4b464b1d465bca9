"""
The orchestrator's ``Trigger`` calls (``~/connected``, ``~/start``) against lost answers.

rmw_fastrtps drops a service's answer when the client's response reader has
not matched on the server's side within 100 ms of the request (seen here:
``failed to send response (timeout): client will not receive response``
from the monitor, and ``flexarm-run`` waited its whole start timeout on that
one request). :func:`~flexarm_ros.orchestrator.run.call_until_success`
withdraws a request not answered in time and sends it again. A server whose
first request is held, never answered, stands for the lost answer here.
"""

import functools
import threading
import time

import pytest
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from ros_helpers import RosHarness, wait_for
from std_srvs.srv import Trigger

from flexarm_ros.contract.diagnostics import START_COMPLETE
from flexarm_ros.orchestrator.graph import OrchestratorError
from flexarm_ros.orchestrator.run import _refused, _start_refusal, call_until_success


class Server:
    """
    A ``Trigger`` service that holds the requests ``hold`` names and refuses ``refuse``.

    ``answers`` gives some requests a ``(success, message)`` of their own.
    """

    def __init__(self, ros, name, hold=(), refuse=(), answers=None):
        self.hold, self.refuse = set(hold), set(refuse)
        self.answers = dict(answers or {})
        self.release = threading.Event()
        self.requests = 0
        self.node = ros.node(f'{name}_server')
        self.node.create_service(Trigger, f'/{name}', self._serve,
                                 callback_group=ReentrantCallbackGroup())

    def _serve(self, request, response):
        self.requests += 1
        k = self.requests
        if k in self.hold:
            self.release.wait(60.0)
        response.success = k not in self.refuse
        response.message = f'request {k}'
        if k in self.answers:
            response.success, response.message = self.answers[k]
        return response


@pytest.fixture(scope='module')
def ros():
    harness = RosHarness(functools.partial(MultiThreadedExecutor, num_threads=6))
    yield harness
    harness.shutdown()


@pytest.fixture
def call(ros):
    servers = []

    # answers come in milliseconds; the waits leave room for a busy machine's stalls, and
    # calls that must be sent once get a long one
    def make(name, deadline=30.0, refusal=None, answer_wait=5.0, **kwargs):
        server = Server(ros, name, **kwargs)
        servers.append(server)
        client = ros.node(f'{name}_client').create_client(Trigger, f'/{name}')
        notes = []
        try:
            message = call_until_success(client, time.monotonic() + deadline, 'server',
                                         refusal or _refused, note=notes.append,
                                         answer_wait=answer_wait)
        except OrchestratorError as exc:
            message = exc
        return message, notes, server
    yield make
    for server in servers:
        server.release.set()


def test_an_answered_call_is_sent_once(call):
    message, notes, server = call('once')
    assert (message, notes, server.requests) == ('request 1', [], 1)


def test_a_call_without_answer_is_sent_again(call):
    message, notes, server = call('lost', hold={1}, answer_wait=1.0)
    assert message == 'request 2' and server.requests == 2
    assert notes == ['no answer from the server to /lost within 1 s: asking again']


def test_a_refused_call_is_repeated_until_accepted(call):
    message, notes, server = call('refused', refuse={1, 2})
    assert (message, notes, server.requests) == ('request 3', [], 3)


def test_no_answer_at_all_times_out_with_the_requests_repeated(call):
    message, notes, server = call('silent', deadline=5.0, hold=set(range(1, 9)), answer_wait=1.0)
    assert isinstance(message, OrchestratorError)
    assert 'waiting for the server to answer /silent (last answer: no answer)' in str(message)
    # every 1 s a new request, each withdrawn; all of them reached the server
    assert len(notes) >= 2
    wait_for(lambda: server.requests == len(notes) + 1, 10.0, 'the requests at the server')


def test_the_plant_complete_after_a_lost_start_answer_counts_as_started(call):
    # the first ~/start started the run; its answer was lost, and the run ended before
    # the request was sent again
    complete = f'{START_COMPLETE} (k = 300, duration = 0.3 s); set a larger duration'
    message, notes, server = call('start', hold={1}, refusal=_start_refusal,
                                  answers={2: (False, complete)}, answer_wait=1.0)
    assert message == complete and server.requests == 2 and len(notes) == 1
    # the plant's other refusals are still refusals; success is success
    message, _, server = call('start_refused', refusal=_start_refusal, answers={
        1: (False, 'refused: the loop is not connected yet (/ns/sim/state)')})
    assert (message, server.requests) == ('request 2', 2)
