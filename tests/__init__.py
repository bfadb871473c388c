"""The test suite, one package per package under test (tests/controllers/ ... tests/latctl/, tests/tools/)
and tests/support/ for helpers. Packages so that test modules are importable as ``tests.<dir>.<module>``
(pytest puts the checkout's root on sys.path) and may share a basename across directories."""
