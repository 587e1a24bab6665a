from exo_cli.cli.main import main

main()
