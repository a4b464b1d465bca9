"""
Figures of a run in the layout of the paper (Gaz et al., CDC 2022).

:func:`plot_run` takes the plain dict of time series of a run (the keys of
:data:`~flexarm_ros.core.simulator.SERIES`, from the simulator or read back
from a recording) and writes

``<name>_states``   Fig. 2: the eight states, actual (dashed black) and
                    estimated (blue);
``<name>_outputs``  Fig. 3: theta_c1, theta_c2 with their references and y_tip;
``<name>_monitor``  Figs. 4, 6, 8: epsilon (log scale, with the threshold)
                    and the flag F;
``<name>_torques``  Figs. 5, 7: commanded against applied torques per motor,
                    and the clamped angles against their references;
``<name>_residual`` the residual detector (``disturbance`` in the dict):
                    ``d_hat_1``, ``d_hat_2`` with their bounds
                    (``residual_bound``, else the constant thresholds), the
                    true disturbance ``u_motor + u_ext - u`` when the dict
                    has the applied torques, and the residual flag.

Event windows (faults red, collisions orange) are shaded on every axis. A
figure none of whose series is in the dict is skipped, and a line whose series
is missing is left out (a recording may hold only some topics). Long series are
reduced to at most ``max_points`` points per line by keeping the minimum and
the maximum of each bucket, so that spikes and oscillation envelopes survive.

matplotlib is imported inside the functions (Agg canvas, no pyplot), so that
importing this module costs nothing and changes no global backend.
"""

import math
import os

import numpy as np

from flexarm_ros.core.metrics import event_records

__all__ = ['FIGURES', 'plot_run', 'reduce_points']

#: Figure names, in the order they are written.
FIGURES = ('states', 'outputs', 'monitor', 'torques', 'residual')

_EVENT_STYLE = {
    'actuator_fault': {'color': 'tab:red', 'label': 'actuator fault'},
    'collision': {'color': 'tab:orange', 'label': 'collision'},
}
_STATE_LABELS = (
    (r'$\theta_1$ [rad]', r'$\dot\theta_1$ [rad/s]'),
    (r'$\theta_2$ [rad]', r'$\dot\theta_2$ [rad/s]'),
    (r'$\delta_1$ [-]', r'$\dot\delta_1$ [1/s]'),
    (r'$\delta_2$ [-]', r'$\dot\delta_2$ [1/s]'),
)


def reduce_points(t, v, max_points=4000):
    """
    Pick at most about ``max_points`` sample indices that keep the shape of ``v``.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times (only its length is used).
    v : array_like, shape (n,)
        Values.
    max_points : int
        Target number of points (>= 4).

    Returns
    -------
    numpy.ndarray of int
        Sorted indices: the first and last samples and, in each of
        ``max_points // 2`` buckets, the positions of the minimum and maximum.

    """
    n = len(t)
    if n <= max_points:
        return np.arange(n)
    v = np.asarray(v, dtype=float)
    buckets = max(1, max_points // 2 - 1)
    size = int(math.ceil(n / buckets))
    m = (n // size) * size
    blocks = np.where(np.isnan(v[:m]), 0.0, v[:m]).reshape(-1, size)
    base = np.arange(blocks.shape[0]) * size
    parts = [base + blocks.argmin(axis=1), base + blocks.argmax(axis=1), [0, n - 1]]
    if m < n:
        tail = v[m:]
        parts.append([m + int(np.nanargmin(tail)) if np.any(np.isfinite(tail)) else m,
                      m + int(np.nanargmax(tail)) if np.any(np.isfinite(tail)) else n - 1])
    return np.unique(np.concatenate([np.asarray(p, dtype=int) for p in parts]))


class _Plotter:
    """Shared state of one :func:`plot_run` call."""

    def __init__(self, series, events, max_points):
        self.s = series
        self.t = np.asarray(series['t'], dtype=float).reshape(-1)
        self.events = event_records(events)
        self.max_points = max_points
        self.t_end = float(self.t[-1]) if self.t.size else 0.0

    def has(self, *keys):
        return all(k in self.s and self.s[k] is not None for k in keys)

    def col(self, key, j=None):
        arr = np.asarray(self.s[key], dtype=float)
        return arr if j is None else arr[:, j]

    def line(self, ax, v, **kwargs):
        idx = reduce_points(self.t, v, self.max_points)
        return ax.plot(self.t[idx], np.asarray(v)[idx], **kwargs)

    def shade(self, ax, with_labels=True):
        seen = set()
        for ev in self.events:
            if ev['start'] > self.t_end:
                continue
            style = _EVENT_STYLE[ev['kind']]
            label = style['label'] if with_labels and ev['kind'] not in seen else None
            seen.add(ev['kind'])
            ax.axvspan(ev['start'], min(ev['end'], self.t_end), color=style['color'],
                       alpha=0.15, lw=0, label=label)

    def finish(self, axes, xlabel_axes):
        for ax in axes:
            ax.grid(True, alpha=0.4)
            if self.t.size:
                ax.set_xlim(float(self.t[0]), self.t_end)
        for ax in xlabel_axes:
            ax.set_xlabel('t [s]')


def _figure(rows, cols, height):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(11.0, height), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    return fig, axes


def _states(pl, title):
    fig, axes = _figure(4, 2, 10.0)
    x = pl.col('x') if pl.has('x') else None
    xh = pl.col('xhat') if pl.has('xhat') else None
    for i in range(8):
        ax = axes[i % 4, i // 4]
        pl.shade(ax, with_labels=i == 0)
        if x is not None:
            pl.line(ax, x[:, i], color='black', ls='--', lw=1.0, label='actual')
        if xh is not None:
            pl.line(ax, xh[:, i], color='tab:blue', lw=1.0, label='estimated')
        ax.set_ylabel(_STATE_LABELS[i % 4][i // 4])
    axes[0, 0].legend(loc='best', fontsize='small')
    pl.finish(axes.flat, axes[-1])
    fig.suptitle(f'{title}: states (actual vs estimated)')
    return fig


def _ref_axes(pl, axes, with_estimate=True):
    y = pl.col('y')
    ref = pl.col('ref') if pl.has('ref') else None
    for j, ax in enumerate(axes):
        pl.shade(ax)
        if ref is not None:
            pl.line(ax, ref[:, j], color='tab:red', ls='--', lw=1.0,
                    label=rf'$\theta_{{c{j + 1},des}}$')
        pl.line(ax, y[:, j], color='black', lw=1.0, label=rf'$\theta_{{c{j + 1}}}$ measured')
        if with_estimate and pl.has('yhat'):
            pl.line(ax, pl.col('yhat', j), color='tab:blue', lw=0.8, alpha=0.8,
                    label=rf'$\hat\theta_{{c{j + 1}}}$')
        ax.set_ylabel(rf'$\theta_{{c{j + 1}}}$ [rad]')
        ax.legend(loc='best', fontsize='small')


def _outputs(pl, title):
    fig, axes = _figure(3, 1, 8.0)
    axes = axes[:, 0]
    _ref_axes(pl, axes[:2])
    ax = axes[2]
    pl.shade(ax)
    pl.line(ax, pl.col('y', 2), color='black', lw=1.0, label=r'$y_{tip}$ measured')
    if pl.has('yhat'):
        pl.line(ax, pl.col('yhat', 2), color='tab:blue', lw=0.8, alpha=0.8,
                label=r'$\hat y_{tip}$')
    ax.set_ylabel(r'$y_{tip}$ [rad]')
    ax.legend(loc='best', fontsize='small')
    pl.finish(axes, axes[-1:])
    fig.suptitle(f'{title}: outputs and references')
    return fig


def _monitor(pl, title, threshold):
    fig, axes = _figure(2, 1, 6.5)
    ax_eps, ax_flag = axes[:, 0]
    pl.shade(ax_eps)
    eps = pl.col('epsilon') if pl.has('epsilon') else np.full(pl.t.shape, np.nan)
    tiny = np.finfo(float).tiny
    positive = eps[np.isfinite(eps) & (eps > 0)]
    floor = max(tiny, float(positive.min()) if positive.size else 1e-16)
    pl.line(ax_eps, np.clip(eps, floor, None), color='tab:blue', lw=1.0,
            label=r'$\varepsilon$')
    if threshold is not None:
        ax_eps.axhline(threshold, color='tab:red', ls='--', lw=1.0,
                       label=rf'$\bar\varepsilon$ = {threshold:g} rad$^2$')
    ax_eps.set_yscale('log')
    ax_eps.set_ylabel(r'$\varepsilon$ [rad$^2$]')
    ax_eps.legend(loc='best', fontsize='small')
    _flag_axes(pl, ax_flag, 'flag', 'F')
    pl.finish(axes.flat, [ax_flag])
    fig.suptitle(f'{title}: monitor')
    return fig


def _flag_axes(pl, ax, key, label):
    """Draw the flag series ``key`` (1, 2, 3; 0 unknown is left out) as exact steps."""
    pl.shade(ax, with_labels=False)
    flag = np.asarray(pl.s[key]).reshape(-1) if pl.has(key) else np.zeros(0)
    if flag.size:
        # Exact steps: only the switch points and the end are needed.
        idx = np.concatenate([[0], np.flatnonzero(flag[1:] != flag[:-1]) + 1])
        tt = np.append(pl.t[idx], pl.t_end)
        ff = np.append(flag[idx], flag[-1]).astype(float)
        ff[ff == 0] = np.nan
        ax.step(tt, ff, where='post', color='black', lw=1.5, label=label)
    ax.set_yticks([1, 2, 3])
    ax.set_yticklabels(['1 not active', '2 normal', '3 anomaly'])
    ax.set_ylim(0.7, 3.3)
    ax.set_ylabel(f'flag {label}')


def _settled_limits(pl, ax, lines):
    """Fit the y range to ``lines`` after the filter's start (the first flag 2), if any."""
    flag = np.asarray(pl.s['residual_flag']).reshape(-1) if pl.has('residual_flag') else []
    start = np.flatnonzero(np.asarray(flag) == 2)
    if not start.size:
        return
    values = np.concatenate([np.asarray(v)[start[0]:] for v in lines])
    values = values[np.isfinite(values)]
    if values.size:
        low, high = float(values.min()), float(values.max())
        pad = 0.1 * (high - low) + 1e-3
        ax.set_ylim(low - pad, high + pad)


def _residual(pl, title, thresholds):
    fig, axes = _figure(3, 1, 8.0)
    axes = axes[:, 0]
    d = pl.col('disturbance')
    if pl.has('residual_bound'):
        bound = pl.col('residual_bound')
    elif thresholds is not None:
        bound = np.broadcast_to(np.asarray(thresholds, dtype=float).reshape(1, 2), d.shape)
    else:
        bound = None
    true = None
    if pl.has('u', 'u_motor'):
        ue = pl.col('u_ext') if pl.has('u_ext') else 0.0
        true = pl.col('u_motor') + ue - pl.col('u')
    for j, ax in enumerate(axes[:2]):
        pl.shade(ax, with_labels=j == 0)
        if true is not None:
            pl.line(ax, true[:, j], color='black', ls='--', lw=1.0,
                    label=f'$d_{j + 1}$ true ($u_m + u_{{ext}} - u$)')
        pl.line(ax, d[:, j], color='tab:blue', lw=1.0, label=rf'$\hat d_{j + 1}$')
        if bound is not None:
            pl.line(ax, bound[:, j], color='tab:red', ls=':', lw=1.0, label='bound')
            pl.line(ax, -bound[:, j], color='tab:red', ls=':', lw=1.0)
        ax.set_ylabel(f'$d_{j + 1}$ [N m]')
        ax.legend(loc='best', fontsize='small')
        _settled_limits(pl, ax, [d[:, j]] + ([] if true is None else [true[:, j]]))
    _flag_axes(pl, axes[2], 'residual_flag', '$F_r$')
    pl.finish(axes, axes[-1:])
    fig.suptitle(f'{title}: residual detector')
    return fig


def _torques(pl, title):
    fig, axes = _figure(2, 2, 7.0)
    u = pl.col('u') if pl.has('u') else None
    um = pl.col('u_motor') if pl.has('u_motor') else None
    if um is not None:
        ue = pl.col('u_ext') if pl.has('u_ext') else np.zeros_like(um)
    for j in range(2):
        ax = axes[0, j]
        pl.shade(ax)
        if u is not None:
            pl.line(ax, u[:, j], color='black', ls='--', lw=1.0,
                    label=f'$u_{j + 1}$ commanded')
        if um is not None:
            pl.line(ax, um[:, j] + ue[:, j], color='tab:blue', lw=1.0,
                    label=f'$u_{{m{j + 1}}} + u_{{ext{j + 1}}}$ applied')
        ax.set_ylabel(f'torque {j + 1} [N m]')
        ax.legend(loc='best', fontsize='small')
    if pl.has('y', 'ref'):
        _ref_axes(pl, axes[1], with_estimate=False)
    pl.finish(axes.flat, axes[-1])
    fig.suptitle(f'{title}: torques and tracking')
    return fig


#: Series of each figure: it is drawn when at least one of them is in the dict.
_NEEDS = {
    'states': ('x', 'xhat'),
    'outputs': ('y',),
    'monitor': ('epsilon', 'flag'),
    'torques': ('u', 'u_motor'),
    'residual': ('disturbance',),
}


def plot_run(series, events, out_dir, name, formats=('png', 'svg'), threshold=None,
             max_points=4000, title=None, dpi=120, residual_threshold=None):
    """
    Write the paper's figures of one run.

    Parameters
    ----------
    series : dict of array_like
        Time series keyed as :data:`~flexarm_ros.core.simulator.SERIES`
        (``t`` required); an optional ``yhat`` (n, 3) adds the estimated
        outputs to the ``outputs`` figure.
    events : sequence
        Faults and collisions (any form :func:`metrics.event_record` takes),
        shaded from start to end (or to the end of the run).
    out_dir : str or os.PathLike
        Created if missing.
    name : str
        File name prefix; files are ``<out_dir>/<name>_<figure>.<format>``.
    formats : sequence of str
        Any format of matplotlib's Agg canvas (``'png'``, ``'svg'``, ``'pdf'``...).
    threshold : float, optional
        Monitor threshold [rad^2], drawn on the epsilon plot.
    max_points : int
        Points per line at most (about).
    title : str, optional
        Figure title prefix; defaults to ``name``.
    dpi : int
        Resolution of raster formats.
    residual_threshold : sequence of 2 floats, optional
        The residual detector's thresholds [N m], drawn as its bounds when
        the series has no ``residual_bound``.

    Returns
    -------
    list of str
        The written paths, figure by figure in :data:`FIGURES` order.

    Raises
    ------
    ValueError
        On an unknown format, a series without ``t`` or ``max_points < 4``.

    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if isinstance(formats, str):
        formats = (formats,)
    supported = FigureCanvasAgg(Figure()).get_supported_filetypes()
    for fmt in formats:
        if fmt not in supported:
            raise ValueError(f'formats: unknown format {fmt!r} '
                             f"(expected one of {', '.join(sorted(supported))})")
    if 't' not in series:
        raise ValueError("series: the time series 't' is missing")
    if max_points < 4:
        raise ValueError(f'max_points: must be >= 4, got {max_points!r}')
    pl = _Plotter(series, events, int(max_points))
    title = name if title is None else title
    os.makedirs(out_dir, exist_ok=True)
    makers = {
        'states': lambda: _states(pl, title),
        'outputs': lambda: _outputs(pl, title),
        'monitor': lambda: _monitor(pl, title, threshold),
        'torques': lambda: _torques(pl, title),
        'residual': lambda: _residual(pl, title, residual_threshold),
    }
    written = []
    for fig_name in FIGURES:
        if not any(pl.has(key) for key in _NEEDS[fig_name]):
            continue
        fig = makers[fig_name]()
        for fmt in formats:
            path = os.path.join(os.fspath(out_dir), f'{name}_{fig_name}.{fmt}')
            fig.savefig(path, format=fmt, dpi=dpi)
            written.append(path)
            fig.set_layout_engine('none')  # keep the layout of the first format
    return written
