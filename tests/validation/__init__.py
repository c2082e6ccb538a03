"""The long statistical studies, marked ``validation`` (tests/conftest.py): the quick check
``pytest -m "not validation"`` leaves them out; the full suite runs them."""
