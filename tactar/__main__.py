from tactar.cli import main

main()
