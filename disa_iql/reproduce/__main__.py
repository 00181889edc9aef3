from disa_iql.reproduce.app import cli

if __name__ == "__main__":
    cli()
