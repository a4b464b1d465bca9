"""
``flexarm-plot BAG --animate FILE``: frames, sizes, windows and the errors.

The bag is ``flexarm-sim collisions --record`` shortened to 1 s with a
collision from 0.4 to 0.6 s; a second bag holds only the sensor topics.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

from flexarm_ros.animation import AnimationError, frame_times, mp4_available
from flexarm_ros.bag import BagWriter
from flexarm_ros.bag.offline import sim_messages
from flexarm_ros.cli.plot import main as plot_main
from flexarm_ros.cli.sim import main as sim_main
from flexarm_ros.core.scenario import apply_overrides, load_scenario
from flexarm_ros.core.simulator import Simulation

SHORT = ['-p', 'duration=1', '-p', 'events=[{type: collision, start: 0.4, end: 0.6, '
         'preset: O2e, force: [-2.0, -1.0]}]']


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('anim') / 'short.mcap'
    assert sim_main(['collisions', *SHORT, '--record', str(path), '--quiet']) == 0
    return path


@pytest.fixture(scope='module')
def sensors_bag(tmp_path_factory):
    scenario = apply_overrides(load_scenario('collisions'), ['duration=0.5', 'events=[]'])
    series = Simulation.from_scenario(scenario).run()
    path = tmp_path_factory.mktemp('sensors') / 'sensors.mcap'
    with BagWriter(path) as writer:
        for topic, msg, log_ns in sim_messages(scenario, series):
            if topic in ('/flexarm/encoders', '/flexarm/tip_deflection/stamped'):
                writer.write_message(topic, msg, log_ns)
    return path


def test_frame_times():
    t = np.arange(1001) * 1e-3
    times, index = frame_times(t, fps=25, speed=1.0)
    assert len(times) == 25 and index[0] == 0
    np.testing.assert_array_equal(index, np.arange(25) * 40)
    times, index = frame_times(t, fps=10, speed=0.5, start=0.2, end=0.7)
    np.testing.assert_allclose(times, 0.2 + 0.05 * np.arange(10))
    np.testing.assert_array_equal(index, 200 + 50 * np.arange(10))
    for kwargs, text in (({'fps': 0}, 'fps'), ({'speed': -1.0}, 'speed'),
                         ({'start': 0.5, 'end': 0.5}, 'window'), ({'end': 2.0}, 'window')):
        with pytest.raises(AnimationError, match=text):
            frame_times(t, **kwargs)


def _gif(path):
    from PIL import Image
    with Image.open(path) as image:
        frames = []
        for i in range(image.n_frames):
            image.seek(i)
            frames.append(np.asarray(image.convert('RGB')))
        return image.format, image.n_frames, image.size, frames


@pytest.mark.parametrize('args, frames, size', [
    (['--fps', '10'], 10, (640, 320)),
    (['--fps', '20', '--speed', '0.5', '--start', '0.2', '--end', '0.45', '--dpi', '40'], 10,
     (320, 160)),
])
def test_gif_has_the_frames_and_size(bag, tmp_path, capsys, args, frames, size):
    out = tmp_path / 'run.gif'
    assert plot_main([str(bag), '--animate', str(out), '--quiet', *args]) == 0
    assert capsys.readouterr().out.split() == [str(out)]
    kind, count, got, images = _gif(out)
    assert (kind, count, got) == ('GIF', frames, size)
    assert all(image.shape == (size[1], size[0], 3) for image in images)
    assert not np.array_equal(images[0], images[-1])  # the arm and the cursor move
    assert os.listdir(tmp_path) == ['run.gif']  # no partial file left


def _red_pixels(image):
    r, g, b = (image[..., i].astype(int) for i in range(3))
    return int(np.count_nonzero((r > 150) & (g < 90) & (b < 90)))


def test_the_force_arrow_shows_during_the_collision(bag, tmp_path):
    out = tmp_path / 'hit.gif'
    # frames at 0.30, 0.35, ..., 0.65 s: the collision acts from 0.4 to 0.6 s
    assert plot_main([str(bag), '--animate', str(out), '--quiet', '--fps', '20',
                      '--start', '0.3', '--end', '0.7']) == 0
    _, count, _, images = _gif(out)
    assert count == 8
    arm = [image[:, : image.shape[1] // 2 - 40] for image in images]  # the arm's axes
    red = [_red_pixels(image) for image in arm]
    acting = [0.4 <= 0.3 + 0.05 * i < 0.6 for i in range(count)]
    assert all(n > 20 for n, on in zip(red, acting) if on), red
    assert all(n < 5 for n, on in zip(red, acting) if not on), red


def test_a_bag_without_the_topics_gets_a_clear_message(sensors_bag, tmp_path, capsys):
    out = tmp_path / 'run.gif'
    assert plot_main([str(sensors_bag), '--animate', str(out)]) == 2
    err = capsys.readouterr().err
    assert 'flexarm-plot: error: --animate: the run has no x, xhat, epsilon, flag' in err
    assert not out.exists()


@pytest.mark.parametrize('args, text', [
    (['--animate', 'run.avi'], 'expected a file name ending in .gif or .mp4'),
    (['--animate', 'run.gif', '--fps', '0'], 'fps: expected a finite number > 0'),
    (['--animate', 'run.gif', '--start', '0.9', '--end', '0.5'], 'window'),
    (['--animate', 'run.gif', '--dpi', '5'], 'dpi'),
    ([], 'expected --out DIR, --animate FILE or both'),
])
def test_bad_animation_arguments(bag, tmp_path, capsys, monkeypatch, args, text):
    monkeypatch.chdir(tmp_path)
    assert plot_main([str(bag), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith('flexarm-plot: error: ') and text in err
    assert os.listdir(tmp_path) == []


@pytest.mark.skipif(mp4_available() is None, reason='imageio-ffmpeg is not installed')
def test_mp4_has_the_frames_and_size(bag, tmp_path):
    import imageio_ffmpeg
    out = tmp_path / 'run.mp4'
    assert plot_main([str(bag), '--animate', str(out), '--quiet', '--fps', '10']) == 0
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert tuple(meta['size']) == (640, 320)
    assert sum(1 for _ in reader) == 10


def test_mp4_without_imageio_ffmpeg_gets_a_clear_message(bag, tmp_path):
    code = ('import sys; sys.modules["imageio_ffmpeg"] = None\n'
            'from flexarm_ros.cli.plot import main\n'
            f'sys.exit(main([{str(bag)!r}, "--animate", {str(tmp_path / "run.mp4")!r}]))')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert 'MP4 needs the imageio-ffmpeg package' in proc.stderr
    assert not (tmp_path / 'run.mp4').exists()
