from ofdpath.cli import main

raise SystemExit(main())
