from disa_iql.reproduce.app import main

if __name__ == "__main__":
    main()
