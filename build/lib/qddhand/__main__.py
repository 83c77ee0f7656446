from qddhand.cli import main

raise SystemExit(main())
