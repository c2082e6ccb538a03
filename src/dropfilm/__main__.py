from dropfilm.cli import main

raise SystemExit(main())
