"""Print the disparity-bin reference width of a checkpoint's model config (``disp_ref_width``).

A new run started from it with ``emr train --init`` needs the same ``--disp-ref-width``.
Usage: python docs/training/compact_v2/ckpt_width.py CHECKPOINT
"""

import sys

from models_src.checkpoint import load_checkpoint

if __name__ == "__main__":
    print(load_checkpoint(sys.argv[1])[1].depth.disp_ref_width)
