from optiguide.cli import main

raise SystemExit(main())
