from visnav.cli import main

main()
