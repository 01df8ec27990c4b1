#define _POSIX_C_SOURCE 200809L
#include <fcntl.h>
#include <semaphore.h>
#include <sys/mman.h>
#include <stdio.h>
#include <unistd.h>
#include "gatewayd_meta.h"

/* read_meta NAME: print the sidecar of segment NAME, read under the segment's semaphore. */
int main(int argc, char **argv) {
    char meta_name[300];
    struct gatewayd_meta m;
    if (argc != 2) return 2;
    snprintf(meta_name, sizeof meta_name, "%s" GATEWAYD_META_SUFFIX, argv[1]);
    sem_t *sem = sem_open(argv[1], 0);          /* no O_CREAT: attach, never create */
    int fd = shm_open(meta_name, O_RDONLY, 0);
    if (sem == SEM_FAILED || fd < 0) { perror(argv[1]); return 1; }
    sem_wait(sem);
    ssize_t n = pread(fd, &m, sizeof m, 0);     /* pread, not mmap: no SIGBUS if it shrinks */
    sem_post(sem);
    if (n != (ssize_t)sizeof m || m.magic != GATEWAYD_META_MAGIC || m.version != GATEWAYD_META_VERSION) return 1;
    printf("seq=%llu quality=%u hash=%016llx pid=%u heartbeat=%llu\n", (unsigned long long)m.seq, m.quality,
           (unsigned long long)m.layout_hash, m.daemon_pid, (unsigned long long)m.heartbeat_mono_ns);
    close(fd);
    sem_close(sem);
    return 0;
}
