"""`python -m model.train ...`: the trainer, as `python3 build.py train ...` runs it."""
import sys

from model.train.trainer import main

sys.exit(main())
