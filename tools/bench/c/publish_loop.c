/* The publish benchmark's baseline: robin_bridge's copy of one struct into a segment, in a loop.
 *
 *   publish_loop NAME SIZE ITERATIONS REPETITIONS
 *
 * Opens as robin_bridge does (sem_open O_CREAT 0600 value 1; shm_open O_CREAT|O_RDWR 0600; ftruncate; mmap),
 * then REPETITIONS times: ITERATIONS x (sem_wait; memcpy SIZE bytes into the mapping; sem_post), timed with
 * CLOCK_MONOTONIC, printing one line per repetition: nanoseconds per iteration. One byte of the source changes
 * every iteration, so every copy carries new content. Unlinks both objects on exit.
 */
#include <fcntl.h>
#include <semaphore.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    if (argc != 5) {
        fprintf(stderr, "usage: %s NAME SIZE ITERATIONS REPETITIONS\n", argv[0]);
        return 64;
    }
    char path[256];
    snprintf(path, sizeof path, "/%s", argv[1]);
    size_t size = (size_t)strtoul(argv[2], NULL, 10);
    long iterations = strtol(argv[3], NULL, 10);
    long repetitions = strtol(argv[4], NULL, 10);
    if (size == 0 || iterations <= 0 || repetitions <= 0) {
        fprintf(stderr, "SIZE, ITERATIONS and REPETITIONS must be positive\n");
        return 64;
    }
    sem_t *sem = sem_open(path, O_CREAT, 0600, 1);
    if (sem == SEM_FAILED) { perror("sem_open"); return 1; }
    int fd = shm_open(path, O_CREAT | O_RDWR, 0600);
    if (fd < 0) { perror("shm_open"); return 1; }
    if (ftruncate(fd, (off_t)size) != 0) { perror("ftruncate"); return 1; }
    uint8_t *shared = mmap(NULL, size, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    if (shared == MAP_FAILED) { perror("mmap"); return 1; }
    uint8_t *source = calloc(1, size);
    if (source == NULL) { perror("calloc"); return 1; }

    for (long r = 0; r < repetitions; r++) {
        double start = now_ns();
        for (long i = 0; i < iterations; i++) {
            source[0] = (uint8_t)i;
            sem_wait(sem);
            memcpy(shared, source, size);
            sem_post(sem);
        }
        printf("%.3f\n", (now_ns() - start) / (double)iterations);
        fflush(stdout);
    }

    munmap(shared, size);
    close(fd);
    sem_close(sem);
    shm_unlink(path);
    sem_unlink(path);
    free(source);
    return 0;
}
