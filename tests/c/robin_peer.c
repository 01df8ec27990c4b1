/* robin_peer.c - a ROBIN segment peer that opens, copies and closes exactly as robin_bridge does, for tests.
 *
 * Built by tests/cpeer.py: gcc -std=c11 -Wall -Werror -I<dir> robin_peer.c -o robin_peer -pthread, where <dir>
 * holds peer_fields.h. That file includes the header rendered by gatewayd.codegen.header and defines
 *   PEER_T             the segment's struct type, e.g. struct conveyor_state
 *   PEER_DEFAULT_NAME  its shm name (the segment name)
 *   peer_fields[]      path, kind and offsetof() of every elementary member (PEER_FIELD_COUNT of them)
 *
 * Usage: robin_peer [--keep] [--name NAME] MODE [ARGS...]
 *   read             sem_wait, memcpy shm -> local, sem_post; print "PATH=VALUE" per member, then "hex=..."
 *   write P=V ...    start from a zeroed struct (robin_bridge copies whole messages), set the members,
 *                    then sem_wait, memcpy local -> shm, sem_post; print "ok"
 *   hold             sem_wait, print "held", then pause() until killed: SIGKILL leaves the semaphore at 0
 *   serve            print "ready", then one command per stdin line: "read", "write P=V ...", "quit";
 *                    EOF is "quit"
 * Opening, as robin_bridge does: sem_open(NAME, O_CREAT, 0700, 1); shm_open(NAME, O_CREAT | O_RDWR, 0700);
 * ftruncate(fd, sizeof(PEER_T)); mmap(MAP_SHARED); close(fd). Leaving, as its destructor does: munmap,
 * shm_unlink, sem_close, sem_unlink -- unless --keep, which robin_bridge has not, for tests that need the
 * objects to outlive the peer. Exit status 0 ok, 1 system error, 2 usage error.
 */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <semaphore.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

enum peer_kind { K_I8, K_U8, K_I16, K_U16, K_I32, K_U32, K_I64, K_U64, K_F32, K_F64, K_STR };

struct peer_field {
    const char *path;
    enum peer_kind kind;
    size_t offset;
    size_t size;
};

#include "peer_fields.h"

static const char *seg_name = PEER_DEFAULT_NAME;
static sem_t *sem;
static PEER_T *shm;

static void die(const char *what) {
    perror(what);
    exit(1);
}

static void robin_open(void) {
    sem = sem_open(seg_name, O_CREAT, 0700, 1);
    if (sem == SEM_FAILED) die("sem_open");
    int fd = shm_open(seg_name, O_CREAT | O_RDWR, 0700);
    if (fd < 0) die("shm_open");
    if (ftruncate(fd, sizeof(PEER_T)) < 0) die("ftruncate");
    shm = mmap(NULL, sizeof(PEER_T), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    if (shm == MAP_FAILED) die("mmap");
    close(fd);
}

static void robin_close(int keep) {
    munmap(shm, sizeof(PEER_T));
    if (!keep) shm_unlink(seg_name);
    sem_close(sem);
    if (!keep) sem_unlink(seg_name);
}

static void print_field(const struct peer_field *f, const unsigned char *base) {
    const void *p = base + f->offset;
    int8_t i8; uint8_t u8; int16_t i16; uint16_t u16; int32_t i32; uint32_t u32;
    int64_t i64; uint64_t u64; float f32; double f64;
    printf("%s=", f->path);
    switch (f->kind) {
    case K_I8: memcpy(&i8, p, 1); printf("%d", i8); break;
    case K_U8: memcpy(&u8, p, 1); printf("%u", u8); break;
    case K_I16: memcpy(&i16, p, 2); printf("%d", i16); break;
    case K_U16: memcpy(&u16, p, 2); printf("%u", u16); break;
    case K_I32: memcpy(&i32, p, 4); printf("%" PRId32, i32); break;
    case K_U32: memcpy(&u32, p, 4); printf("%" PRIu32, u32); break;
    case K_I64: memcpy(&i64, p, 8); printf("%" PRId64, i64); break;
    case K_U64: memcpy(&u64, p, 8); printf("%" PRIu64, u64); break;
    case K_F32: memcpy(&f32, p, 4); printf("%.9g", f32); break;
    case K_F64: memcpy(&f64, p, 8); printf("%.17g", f64); break;
    case K_STR: printf("%.*s", (int)strnlen((const char *)p, f->size), (const char *)p); break;
    }
    printf("\n");
}

static void do_read(void) {
    PEER_T local;
    if (sem_wait(sem) < 0) die("sem_wait");
    memcpy(&local, shm, sizeof local);
    sem_post(sem);
    for (size_t i = 0; i < PEER_FIELD_COUNT; i++) print_field(&peer_fields[i], (const unsigned char *)&local);
    printf("hex=");
    for (size_t i = 0; i < sizeof local; i++) printf("%02x", ((const unsigned char *)&local)[i]);
    printf("\n");
    fflush(stdout);
}

static int set_field(unsigned char *base, const char *assignment) {
    const char *eq = strchr(assignment, '=');
    if (eq == NULL) return -1;
    size_t len = (size_t)(eq - assignment);
    const char *v = eq + 1;
    for (size_t i = 0; i < PEER_FIELD_COUNT; i++) {
        const struct peer_field *f = &peer_fields[i];
        if (strlen(f->path) != len || strncmp(f->path, assignment, len) != 0) continue;
        void *p = base + f->offset;
        long long s = strtoll(v, NULL, 0);
        unsigned long long u = strtoull(v, NULL, 0);
        int8_t i8 = (int8_t)s; uint8_t u8 = (uint8_t)u; int16_t i16 = (int16_t)s; uint16_t u16 = (uint16_t)u;
        int32_t i32 = (int32_t)s; uint32_t u32 = (uint32_t)u; int64_t i64 = (int64_t)s; uint64_t u64 = (uint64_t)u;
        float f32 = strtof(v, NULL); double f64 = strtod(v, NULL);
        switch (f->kind) {
        case K_I8: memcpy(p, &i8, 1); break;
        case K_U8: memcpy(p, &u8, 1); break;
        case K_I16: memcpy(p, &i16, 2); break;
        case K_U16: memcpy(p, &u16, 2); break;
        case K_I32: memcpy(p, &i32, 4); break;
        case K_U32: memcpy(p, &u32, 4); break;
        case K_I64: memcpy(p, &i64, 8); break;
        case K_U64: memcpy(p, &u64, 8); break;
        case K_F32: memcpy(p, &f32, 4); break;
        case K_F64: memcpy(p, &f64, 8); break;
        case K_STR: snprintf((char *)p, f->size, "%s", v); break; /* robin_bridge's string copy */
        }
        return 0;
    }
    return -1;
}

static int do_write(int argc, char **argv) {
    PEER_T local;
    memset(&local, 0, sizeof local);
    for (int i = 0; i < argc; i++) {
        if (set_field((unsigned char *)&local, argv[i]) < 0) {
            fprintf(stderr, "robin_peer: unknown member in %s\n", argv[i]);
            return 2;
        }
    }
    if (sem_wait(sem) < 0) die("sem_wait");
    memcpy(shm, &local, sizeof local);
    sem_post(sem);
    printf("ok\n");
    fflush(stdout);
    return 0;
}

static void do_hold(void) {
    if (sem_wait(sem) < 0) die("sem_wait");
    printf("held\n");
    fflush(stdout);
    for (;;) pause();
}

static void do_serve(void) {
    char line[8192];
    printf("ready\n");
    fflush(stdout);
    while (fgets(line, sizeof line, stdin) != NULL) {
        char *argv[256];
        int argc = 0;
        for (char *tok = strtok(line, " \t\r\n"); tok != NULL && argc < 256; tok = strtok(NULL, " \t\r\n"))
            argv[argc++] = tok;
        if (argc == 0) continue;
        if (strcmp(argv[0], "read") == 0) {
            do_read();
        } else if (strcmp(argv[0], "write") == 0) {
            if (do_write(argc - 1, argv + 1) != 0) { printf("error\n"); fflush(stdout); }
        } else if (strcmp(argv[0], "quit") == 0) {
            break;
        } else {
            printf("error unknown command %s\n", argv[0]);
            fflush(stdout);
        }
    }
}

int main(int argc, char **argv) {
    int keep = 0;
    int i = 1;
    for (; i < argc && strncmp(argv[i], "--", 2) == 0; i++) {
        if (strcmp(argv[i], "--keep") == 0) keep = 1;
        else if (strcmp(argv[i], "--name") == 0 && i + 1 < argc) seg_name = argv[++i];
        else { fprintf(stderr, "robin_peer: unknown option %s\n", argv[i]); return 2; }
    }
    if (i >= argc) {
        fprintf(stderr, "usage: robin_peer [--keep] [--name NAME] read|write P=V...|hold|serve\n");
        return 2;
    }
    const char *mode = argv[i++];
    int status = 0;
    robin_open();
    if (strcmp(mode, "read") == 0) do_read();
    else if (strcmp(mode, "write") == 0) status = do_write(argc - i, argv + i);
    else if (strcmp(mode, "hold") == 0) do_hold();
    else if (strcmp(mode, "serve") == 0) do_serve();
    else { fprintf(stderr, "robin_peer: unknown mode %s\n", mode); status = 2; }
    robin_close(keep);
    return status;
}
