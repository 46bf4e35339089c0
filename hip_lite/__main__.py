from hip_lite.cli import main

raise SystemExit(main())
