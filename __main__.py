"""`python -m physkel`: the same command line as the `physkel` script."""
from physkel.service.cli import main

raise SystemExit(main())
