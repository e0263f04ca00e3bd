from usdbtf.cli import run

if __name__ == "__main__":  # not in a worker process that multiprocessing spawns from this module
    run()
