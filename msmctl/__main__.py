from msmctl.cli.main import main

main()
