from didi_cli.cli import main

main()
