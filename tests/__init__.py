"""The tests, a package with one subpackage per package of momdp_gen (tests/formats/ for
momdp_gen.formats, ...): as packages, modules of the same name in two folders do not
collide, and `from tests.helpers import ...` works from any of them."""
