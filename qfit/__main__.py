from qfit.cli import main

raise SystemExit(main())
