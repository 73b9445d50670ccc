#!/usr/bin/python3
"""Regenerates the sklearn fixtures used by tests/splits (Debian python3-sklearn 1.2.1, numpy 1.24.2):

    /usr/bin/python3 tests/data/splits/make_sklearn_fixture.py

Each fixture lists, one per line, the 0-based input line indices that
sklearn.model_selection.train_test_split(lines, test_size=0.2, random_state=42) puts in the test
(= validation) side, in sklearn's order, then a line '--', then the train side, in sklearn's order.
"""
import os
from sklearn.model_selection import train_test_split

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..", "..", "..")


def fixture(n, out):
    train, test = train_test_split(list(range(n)), test_size=0.2, random_state=42)
    with open(out, "w") as f:
        f.write("\n".join(map(str, test)) + "\n--\n" + "\n".join(map(str, train)) + "\n")


# The real New York same-area training file (../shared/data/vigor_splits) has 13885 lines.
fixture(13885, os.path.join(HERE, "sklearn_split_13885.txt"))
# The excerpt in tests/data/vigor (120 lines per city) and sizes around it.
for n in (120, 360, 7, 1000):
    fixture(n, os.path.join(HERE, "sklearn_split_%d.txt" % n))
