/* The host's floor for the 500 Hz loop, in C (quadcascade/floor.py compiles it at run time).
 *
 *   floor echo            bind 127.0.0.1:0, print the port, echo every datagram until an empty one
 *   floor ping PORT N US  send a 64-byte datagram to PORT every US microseconds (sleeping to each
 *                         deadline, as the plant does), wait for its echo, print each round trip in ns;
 *                         then an empty datagram ends the echo
 */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static int echo(void) {
    int s = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in a = {0};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (s < 0 || bind(s, (struct sockaddr *)&a, sizeof a) < 0) return 1;
    socklen_t n = sizeof a;
    getsockname(s, (struct sockaddr *)&a, &n);
    printf("%d\n", ntohs(a.sin_port));
    fflush(stdout);
    char buf[2048];
    for (;;) {
        struct sockaddr_in from;
        socklen_t fl = sizeof from;
        ssize_t k = recvfrom(s, buf, sizeof buf, 0, (struct sockaddr *)&from, &fl);
        if (k <= 0) return 0;
        sendto(s, buf, (size_t)k, 0, (struct sockaddr *)&from, fl);
    }
}

static int ping(int port, int count, long period_us) {
    int s = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in to = {0};
    to.sin_family = AF_INET;
    to.sin_port = htons((unsigned short)port);
    to.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    struct timeval tv = {1, 0};  /* a lost echo: skipped after 1 s */
    if (s < 0 || setsockopt(s, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv) < 0) return 1;
    char msg[64], buf[2048];
    memset(msg, 'q', sizeof msg);
    struct timespec due;
    clock_gettime(CLOCK_MONOTONIC, &due);
    for (int i = 0; i < count; i++) {
        due.tv_nsec += period_us * 1000L;
        while (due.tv_nsec >= 1000000000L) { due.tv_nsec -= 1000000000L; due.tv_sec++; }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &due, NULL);
        long long t0 = now_ns();
        sendto(s, msg, sizeof msg, 0, (struct sockaddr *)&to, sizeof to);
        if (recv(s, buf, sizeof buf, 0) == (ssize_t)sizeof msg) printf("%lld\n", now_ns() - t0);
    }
    sendto(s, msg, 0, 0, (struct sockaddr *)&to, sizeof to);
    return 0;
}

int main(int argc, char **argv) {
    if (argc == 2 && strcmp(argv[1], "echo") == 0) return echo();
    if (argc == 5 && strcmp(argv[1], "ping") == 0) return ping(atoi(argv[2]), atoi(argv[3]), atol(argv[4]));
    fprintf(stderr, "usage: floor echo | floor ping PORT COUNT PERIOD_US\n");
    return 2;
}
