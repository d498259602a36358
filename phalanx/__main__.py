from phalanx.shell.cli import main

raise SystemExit(main())
