"""
Animations of a run: the arm, true and estimated, beside the monitor's strip.

:func:`animate_run` takes the series of a run (the simulator's, or a bag's
read back by :func:`~flexarm_ros.bag.series.series_from_bag`) and writes a GIF
(with Pillow, which comes with matplotlib) or an MP4 (with the ffmpeg of the
``imageio-ffmpeg`` package, the ``video`` extra), drawing only what moves on
each frame (blitting, see :class:`_FrameWriter`). On the left, the arm
in its plane (:mod:`flexarm_ros.core.geometry`): link 1, the deformed forearm
in the colour of the monitor's flag, the estimated arm translucent blue, the
reference as a thin orange rigid arm, and each contact force as an arrow at
its point while it acts. On the right, epsilon (log scale, with the
threshold) and the flag over the window, with a cursor at the frame's time.

Frame ``i`` shows the newest sample at or before ``start + i speed / fps``;
a window of ``D`` s gives ``round(D fps / speed)`` frames (at least one).
"""

import math
import os

import numpy as np

from flexarm_ros.core.geometry import (
    active_forces, arm_points, flag_color, FORCE_SCALE, reference_points)

__all__ = ['AnimationError', 'FORMATS', 'NEEDED', 'animate_run', 'frame_times',
           'mp4_available']

#: File suffixes written, and the writer of each.
FORMATS = {'.gif': 'pillow', '.mp4': 'ffmpeg'}
#: Series an animation needs.
NEEDED = ('t', 'x', 'xhat', 'epsilon', 'flag')
_SIZE = (8.0, 4.0)


class AnimationError(ValueError):
    """An animation cannot be made of these series or with these settings."""


def mp4_available():
    """Return the ffmpeg of ``imageio-ffmpeg``, or None when the package is not installed."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:
        return None


def frame_times(t, fps=25.0, speed=1.0, start=None, end=None):
    """
    Return the times of the frames and the sample each shows.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times [s], increasing.
    fps : float
        Frames per second of the animation (> 0).
    speed : float
        Seconds of the run per second of the animation (> 0).
    start, end : float, optional
        The window [s]; default the whole run.

    Returns
    -------
    times : numpy.ndarray, shape (m,)
        Run time of each frame [s].
    index : numpy.ndarray of int, shape (m,)
        Sample shown by each frame.

    Raises
    ------
    AnimationError
        On a bad rate, speed or window.

    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise AnimationError('the run has no samples')
    for name, value in (('fps', fps), ('speed', speed)):
        if not (isinstance(value, (int, float)) and 0.0 < value < math.inf):
            raise AnimationError(f'{name}: expected a finite number > 0, got {value!r}')
    start = float(t[0]) if start is None else float(start)
    end = float(t[-1]) if end is None else float(end)
    if not (t[0] <= start < end <= t[-1] + 1e-9):
        raise AnimationError(f'window: expected {t[0]:g} <= start < end <= {t[-1]:g} s, got '
                             f'start = {start:g}, end = {end:g}')
    count = max(1, int(round((end - start) * fps / speed)))
    times = start + np.arange(count) * (speed / fps)
    index = np.clip(np.searchsorted(t, times + 1e-12, side='right') - 1, 0, t.size - 1)
    return times, index


def _check(series, path):
    missing = [key for key in NEEDED if key not in series]
    if missing:
        raise AnimationError(f"the run has no {', '.join(missing)} (the animation needs "
                             f'sim/state, estimated_state and the monitor outputs)')
    suffix = os.path.splitext(os.fspath(path))[1].lower()
    if suffix not in FORMATS:
        raise AnimationError(f'{os.fspath(path)!r}: expected a file name ending in '
                             f"{' or '.join(FORMATS)}")
    if suffix == '.mp4' and mp4_available() is None:
        raise AnimationError('MP4 needs the imageio-ffmpeg package (pip install '
                             "'flexarm_ros[video]' or imageio-ffmpeg); write a .gif instead")
    return suffix


class _FrameWriter:
    """
    Frames (RGB arrays) into a GIF (Pillow) or an MP4 (imageio-ffmpeg's ffmpeg).

    matplotlib's ``PillowWriter`` and ``FFMpegWriter`` redraw the whole
    figure for every frame (its axes, ticks and labels: most of the time);
    here the figure's still part is drawn once and each frame only redraws
    what moves (blitting), then goes to the same encoders.
    """

    def __init__(self, path, suffix, fps, size):
        self.path = os.fspath(path)
        self.suffix = suffix
        self.fps = fps
        self.size = size
        self.frames = []
        self._ffmpeg = None

    def __enter__(self):
        if self.suffix == '.mp4':
            import imageio_ffmpeg
            self._ffmpeg = imageio_ffmpeg.write_frames(
                self.path, self.size, fps=self.fps, codec='libx264', pix_fmt_out='yuv420p',
                macro_block_size=2, quality=7)
            self._ffmpeg.send(None)
        return self

    def add(self, rgb):
        """Append a frame, shape (height, width, 3), uint8."""
        if self._ffmpeg is not None:
            self._ffmpeg.send(np.ascontiguousarray(rgb).tobytes())
            return
        from PIL import Image
        self.frames.append(Image.fromarray(np.ascontiguousarray(rgb)).quantize(
            colors=64, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE))

    def __exit__(self, kind, value, traceback):
        if self._ffmpeg is not None:
            self._ffmpeg.close()
            return False
        if kind is None and self.frames:
            self.frames[0].save(self.path, format='GIF', save_all=True,
                                append_images=self.frames[1:], loop=0,
                                duration=1000.0 / self.fps, optimize=False, disposal=1)
        return False


def _strip(ax_eps, ax_flag, t, eps, flag, threshold, start, end):
    from flexarm_ros.plotting import reduce_points
    sel = (t >= start) & (t <= end)
    ts, es, fs = t[sel], eps[sel], flag[sel]
    keep = reduce_points(ts, es, 2000)
    pos = np.where(es[keep] > 0.0, es[keep], np.nan)
    ax_eps.semilogy(ts[keep], pos, color='tab:blue', lw=0.8)
    if threshold is not None:
        ax_eps.axhline(threshold, color='tab:red', ls='--', lw=0.8, label='threshold')
        ax_eps.legend(loc='upper left', fontsize=7)
    ax_eps.set_ylabel(r'$\varepsilon$ [rad$^2$]', fontsize=8)
    ax_flag.step(ts, fs, where='post', color='k', lw=1.0)
    ax_flag.set_ylim(0.5, 3.5)
    ax_flag.set_yticks([1, 2, 3])
    ax_flag.set_ylabel('flag', fontsize=8)
    ax_flag.set_xlabel('t [s]', fontsize=8)
    for ax in (ax_eps, ax_flag):
        ax.set_xlim(start, end)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    return [ax.axvline(start, color='tab:orange', lw=1.2) for ax in (ax_eps, ax_flag)]


def animate_run(series, events, path, model, threshold=None, fps=25.0, speed=1.0, start=None,
                end=None, dpi=80, progress=None):
    """
    Write an animation of a run.

    Parameters
    ----------
    series : dict of numpy.ndarray
        ``t``, ``x``, ``xhat``, ``epsilon``, ``flag`` (:data:`NEEDED`) and,
        if present, ``ref``.
    events : sequence
        The run's events (collisions draw their force while they act).
    path : str or os.PathLike
        The ``.gif`` or ``.mp4`` file.
    model : FlexarmParams
        The model of the run (the arm's shape).
    threshold : float, optional
        The monitor's threshold, drawn on epsilon.
    fps, speed, start, end : float
        See :func:`frame_times`.
    dpi : int
        Pixels per inch; the frames are ``8 dpi`` by ``4 dpi`` pixels.
    progress : callable, optional
        Called with the fraction done after each frame.

    Returns
    -------
    int
        The number of frames written.

    Raises
    ------
    AnimationError
        On missing series, a bad setting or a format without its writer.

    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    suffix = _check(series, path)
    t = np.asarray(series['t'], dtype=float)
    times, index = frame_times(t, fps, speed, start, end)
    if not (isinstance(dpi, int) and 10 <= dpi <= 600):
        raise AnimationError(f'dpi: expected an integer in [10, 600], got {dpi!r}')
    x = np.asarray(series['x'], dtype=float)[index, :4]
    xhat = np.asarray(series['xhat'], dtype=float)[index, :4]
    flags = np.asarray(series['flag'], dtype=float)
    true_pts = arm_points(np.nan_to_num(x), model)
    est_pts = arm_points(np.nan_to_num(xhat), model)
    ref_pts = None
    if 'ref' in series:
        ref_pts = reference_points(np.asarray(series['ref'], dtype=float)[index, :2], model)
    collisions = [i for i, ev in enumerate(events) if hasattr(ev, 'link')]

    fig = Figure(figsize=_SIZE, dpi=dpi)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.2), left=0.04, right=0.98, top=0.93,
                            bottom=0.12, wspace=0.22, hspace=0.15)
    ax = fig.add_subplot(grid[:, 0])
    reach = 1.1 * (model.l1 + model.l2)
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect('equal')
    ax.set_xticks([])
    ax.set_yticks([])
    ax.plot([0.0], [0.0], 'ks', ms=6)
    ref_line, = ax.plot([], [], color='tab:orange', lw=1.0, alpha=0.7, label='reference')
    est_line, = ax.plot([], [], color='tab:blue', lw=3.0, alpha=0.45, label='estimate')
    link1, = ax.plot([], [], color='0.25', lw=4.0, solid_capstyle='round')
    fore, = ax.plot([], [], lw=3.0, color=flag_color(2), solid_capstyle='round', label='true')
    tip, = ax.plot([], [], 'o', color=flag_color(2), ms=6)
    arrows = {i: ax.annotate('', xy=(0, 0), xytext=(0, 0), visible=False,
                             arrowprops={'arrowstyle': '-|>', 'color': 'tab:red', 'lw': 2.0})
              for i in collisions}
    ax.legend(loc='lower left', fontsize=7)
    title = ax.set_title('', fontsize=9)
    ax_eps = fig.add_subplot(grid[0, 1])
    ax_flag = fig.add_subplot(grid[1, 1], sharex=ax_eps)
    ax_eps.tick_params(labelbottom=False)
    cursors = _strip(ax_eps, ax_flag, t, np.asarray(series['epsilon'], dtype=float), flags,
                     threshold, times[0], max(times[-1], times[0] + 1e-3))

    dynamic = [ref_line, est_line, link1, fore, tip, title, *arrows.values(), *cursors]
    for artist in dynamic:
        artist.set_animated(True)
    canvas = fig.canvas
    canvas.draw()  # the still part, once
    background = canvas.copy_from_bbox(fig.bbox)
    count = len(times)
    with _FrameWriter(path, suffix, fps, canvas.get_width_height()) as writer:
        for i in range(count):
            k = index[i]
            flag = None if math.isnan(flags[k]) else int(flags[k])
            color = flag_color(flag)
            arm = true_pts[i]
            link1.set_data(arm[:2, 0], arm[:2, 1])
            fore.set_data(arm[1:, 0], arm[1:, 1])
            fore.set_color(color)
            tip.set_data(arm[-1:, 0], arm[-1:, 1])
            tip.set_color(color)
            est_line.set_visible(bool(np.all(np.isfinite(xhat[i]))))
            est_line.set_data(est_pts[i, :, 0], est_pts[i, :, 1])
            if ref_pts is not None and np.all(np.isfinite(ref_pts[i])):
                ref_line.set_data(ref_pts[i, :, 0], ref_pts[i, :, 1])
            active = {j: (pt, f) for j, pt, f in active_forces(t[k], events, x[i], model)}
            for j, arrow in arrows.items():
                arrow.set_visible(j in active)
                if j in active:
                    pt, f = active[j]
                    arrow.xy = tuple(pt)
                    arrow.set_position(tuple(pt - FORCE_SCALE * f))
            for cursor in cursors:
                cursor.set_xdata([times[i], times[i]])
            title.set_text(f't = {times[i]:6.2f} s   flag {flag if flag is not None else "?"}')
            canvas.restore_region(background)
            for artist in dynamic:
                fig.draw_artist(artist)
            writer.add(np.asarray(canvas.buffer_rgba())[..., :3])
            if progress is not None:
                progress((i + 1) / count)
    return count
