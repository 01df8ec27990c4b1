/* robin_open.c - open an existing segment exactly as robin_bridge does, and report what the kernel says.
 *
 * Built by tests/test_doctor.py: gcc -std=c11 -Wall -Wextra -Werror robin_open.c -o robin_open -pthread -lrt
 *
 * Usage: robin_open NAME
 *   sem_open(NAME, O_CREAT, 0660, 1), then shm_open(NAME, O_CREAT | O_RDWR, 0660), the flags robin_bridge uses
 *   (the mode only matters when the object is missing). Prints one line per call, "sem_open=ok" or
 *   "sem_open=EACCES" (the errno's name, or its number), the same for shm_open, then closes what it opened.
 *   It never unlinks: the objects belong to gatewayd. Exit status 0 when both calls were made, 2 on usage.
 *
 * With fs.protected_regular >= 1 the kernel refuses an O_CREAT open of an existing file in sticky /dev/shm
 * owned by neither the opener nor root, whatever its mode; glibc's sem_open opens an existing semaphore file
 * without O_CREAT (it creates only after ENOENT), so only the shm_open meets that check.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <fcntl.h>
#include <semaphore.h>
#include <stdio.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

static void report(const char *call, int err) {
    switch (err) {
    case 0: printf("%s=ok\n", call); break;
    case EACCES: printf("%s=EACCES\n", call); break;
    case EPERM: printf("%s=EPERM\n", call); break;
    case ENOENT: printf("%s=ENOENT\n", call); break;
    default: printf("%s=%d\n", call, err); break;
    }
}

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: robin_open NAME\n");
        return 2;
    }
    sem_t *sem = sem_open(argv[1], O_CREAT, 0660, 1);
    report("sem_open", sem == SEM_FAILED ? errno : 0);
    int fd = shm_open(argv[1], O_CREAT | O_RDWR, 0660);
    report("shm_open", fd < 0 ? errno : 0);
    if (fd >= 0) close(fd);
    if (sem != SEM_FAILED) sem_close(sem);
    return 0;
}
