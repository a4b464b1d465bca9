"""
Output files of the command-line tools, written whole or not at all.

:func:`write_atomic` writes a file through a temporary file in the same
directory and :func:`os.replace` s it onto the target, so that a full disk
or an error in the middle never leaves a cut file at the target path (an
existing file there is kept until the new one is complete).
:func:`write_figures` does the same for a set of figures: they are rendered
into a temporary directory inside the target directory and moved into it one
by one. Temporary files are removed on failure.

:class:`OutputError` collects the failures of several independent outputs
(:func:`flexarm_ros.cli.sim.write_outputs`).
"""

import os
import shutil
import tempfile

__all__ = ['OutputError', 'write_atomic', 'write_figures']


class OutputError(OSError):
    """
    Some outputs could not be written; the others were.

    Parameters
    ----------
    failures : list of tuple
        ``(what, exception)`` per output that failed, e.g.
        ``('--save run.csv', OSError(...))``.

    """

    def __init__(self, failures):
        """Keep the failures; the message lists them."""
        self.failures = list(failures)
        super().__init__('; '.join(f'{what}: {exc}' for what, exc in self.failures))


def _umask():
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path, write):
    """
    Write ``path`` whole or not at all.

    Parameters
    ----------
    path : str or os.PathLike
        The target file; replaced only once the new content is complete.
    write : callable
        Called with the path of a temporary file next to ``path`` (with the
        same suffix) that it must write.

    Raises
    ------
    OSError
        If the temporary file cannot be created, written or moved; it is
        removed then, and ``path`` is left as it was. Any other exception of
        ``write`` is passed on likewise.

    """
    path = os.path.abspath(os.fspath(path))
    directory, name = os.path.split(path)
    suffix = os.path.splitext(name)[1]
    fd, tmp = tempfile.mkstemp(prefix=f'.{name}.', suffix=f'.partial{suffix}', dir=directory)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_figures(directory, render):
    """
    Render figures into ``directory``, each file whole or not at all.

    Parameters
    ----------
    directory : str
        The target directory (created if missing).
    render : callable
        Called with a temporary directory inside ``directory``; writes the
        figures there and returns their paths.

    Returns
    -------
    list of str
        The paths of the figures in ``directory``.

    Raises
    ------
    OSError
        If the directory or a figure cannot be written; the temporary
        directory is removed then.

    """
    os.makedirs(directory, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix='.figures-', suffix='.partial', dir=directory)
    try:
        out = []
        for written in render(tmp):
            target = os.path.join(directory, os.path.relpath(written, tmp))
            os.replace(written, target)
            out.append(target)
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
