"""``python -m flexarm_ros.schema --markdown``: print the README's parameter tables."""

import argparse
import sys

from flexarm_ros.schema.markdown import tables


def main(argv=None):
    """Print the parameter tables generated from the schema."""
    parser = argparse.ArgumentParser(prog='python -m flexarm_ros.schema',
                                     description=__doc__.split(':', 1)[1].strip())
    parser.add_argument('--markdown', action='store_true', required=True,
                        help='print the Markdown tables of the node parameters')
    parser.parse_args(argv)
    sys.stdout.write(tables())
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
