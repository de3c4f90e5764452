import os
import sys

# The tests import helpers.py and mbp_reference.py from this folder.
sys.path.insert(0, os.path.dirname(__file__))
