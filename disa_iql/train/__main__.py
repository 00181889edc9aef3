"""``python -m disa_iql.train [overrides]``: see ``conf/train.yaml`` and disa_iql/train/app.py."""

from disa_iql.train.app import main

if __name__ == "__main__":
    main()
