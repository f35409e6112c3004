from simbench.cli import main

raise SystemExit(main())
