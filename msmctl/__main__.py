from msmctl.cli.app import main

main()
