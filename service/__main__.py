import sys

from service.main import serve

if __name__ == "__main__":  # spawned workers import this module too; they must not serve
    sys.exit(serve())
